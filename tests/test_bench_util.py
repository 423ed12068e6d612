"""benchmarks._util.save_result: what it records of how a figure was measured, and how it writes."""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path

import pytest

import benchmarks._util as util


def _main_as(monkeypatch: pytest.MonkeyPatch, module: str | None) -> None:
    main = types.ModuleType("__main__")
    main.__spec__ = None if module is None else types.SimpleNamespace(name=module)  # type: ignore[assignment]
    monkeypatch.setitem(sys.modules, "__main__", main)


@pytest.mark.parametrize(
    ("running", "name", "command"),
    [
        ("benchmarks.async_teacher.what_if", "async_teacher_what_if",
         "python -m benchmarks.async_teacher.what_if --only as_run"),
        ("benchmarks.async_teacher.__main__", "async_teacher",
         "python -m benchmarks.async_teacher --only as_run"),
        (None, "heuristic_driver-highway-0", "python -m benchmarks.heuristic_driver --only as_run"),
        ("pytest.__main__", "replicas", "python -m benchmarks.replicas --only as_run"),
    ],
)  # fmt: skip
def test_the_command_names_the_module_that_ran(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, running: str | None, name: str, command: str
) -> None:
    monkeypatch.setattr(util, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(sys, "argv", ["ignored", "--only", "as_run"])
    _main_as(monkeypatch, running)
    path = util.save_result(name, {"x": 1}, tmp_path / "deep" / "copy.json")
    saved = json.loads(path.read_text())
    assert saved["x"] == 1 and saved["_meta"]["command"] == command
    assert json.loads((tmp_path / "deep" / "copy.json").read_text()) == saved


def test_a_failed_write_leaves_the_old_result_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(util, "RESULTS", tmp_path)
    path = util.save_result("x", {"old": True})

    def full(self: Path, target: Path) -> Path:  # the new text written, the rename refused
        raise OSError("disk full")

    monkeypatch.setattr(Path, "replace", full)
    with pytest.raises(OSError, match="disk full"):
        util.save_result("x", {"new": True})
    monkeypatch.undo()
    assert json.loads(path.read_text())["old"] is True
