"""Files that a crash or a power cut leaves whole: the old content or the new, never torn.

:func:`write_atomically` writes text or bytes; :func:`replacing` gives a writer that takes a
file name (pandas, torch, Stable-Baselines3) a temporary path, and puts the file in place once
the writer is done. Either way the new file is fsynced, renamed over the old one and its folder
fsynced, so that the rename itself survives a power cut.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

SUFFIX = ".tmp"  # the temporary file is the target's name plus this, in the same folder


def write_atomically(path: Path, text: str | bytes) -> None:
    """``path`` holds the old text (or bytes) or the new, never a torn one, and the new one
    survives a power cut."""
    data = text if isinstance(text, bytes) else text.encode("utf-8")
    with replacing(path) as tmp, tmp.open("wb") as f:
        f.write(data)


@contextlib.contextmanager
def replacing(path: Path | str) -> Iterator[Path]:
    """A temporary path beside ``path`` to write the new file to; when the block ends, the file
    written there replaces ``path``. A block that raises leaves ``path`` as it was and removes
    the temporary file; one that writes nothing there raises :class:`FileNotFoundError`
    naming it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + SUFFIX)
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f"the writer left no file at {tmp} to replace {path} with")
        _fsync(tmp, os.O_RDONLY)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync(path.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))


def _fsync(path: Path, flags: int) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
