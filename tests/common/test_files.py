"""``common.files``: a file is replaced whole or not at all, and the new one is on the disk."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pandas as pd
import pytest

from common.files import SUFFIX, replacing, write_atomically


def test_text_and_bytes_replace_the_file_and_make_its_folder(tmp_path: Path) -> None:
    path = tmp_path / "new" / "deeper" / "state.json"
    write_atomically(path, '{"a": 1}')
    assert path.read_text() == '{"a": 1}'
    write_atomically(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in path.parent.iterdir()) == ["state.json"]


def test_a_writer_that_fails_halfway_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "rows.parquet"
    path.write_text("old")

    class DiskFull(OSError):
        pass

    with pytest.raises(DiskFull), replacing(path) as tmp:
        tmp.write_text("half of the new")
        raise DiskFull("no space left")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rows.parquet"]


def test_a_writer_that_writes_nothing_is_an_error_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "model.zip"
    path.write_text("old")
    with pytest.raises(FileNotFoundError, match=r"no file at .*model\.zip\.tmp"), replacing(path):
        pass
    assert path.read_text() == "old"


def test_a_library_writer_writes_to_the_temporary_path(tmp_path: Path) -> None:
    path = tmp_path / "labels.parquet"
    frame = pd.DataFrame({"x": [1, 2, 3]})
    with replacing(path) as tmp:
        assert tmp == tmp_path / ("labels.parquet" + SUFFIX) and not path.exists()
        frame.to_parquet(tmp, index=False)
    pd.testing.assert_frame_equal(pd.read_parquet(path), frame)
    assert not tmp.exists()


def test_the_new_file_and_the_rename_are_fsynced_before_it_returns(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    synced: list[tuple[str, bool]] = []  # (what the descriptor is, whether the target exists)
    path = tmp_path / "progress.json"
    real = os.fsync

    def fsync(fd: int) -> None:
        kind = "folder" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file"
        synced.append((kind, path.exists()))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    write_atomically(path, "{}")
    # the data before the rename (the target is not there yet), the folder after it
    assert synced == [("file", False), ("folder", True)]
