"""Files that a crash or a power cut leaves whole: the old content or the new, never torn."""

from __future__ import annotations

import os
from pathlib import Path


def write_atomically(path: Path, text: str | bytes) -> None:
    """``path`` holds the old text (or bytes) or the new, never a torn one, and the new one
    survives a power cut (a temporary file beside it, fsynced, renamed over it, the folder
    fsynced)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    data = text if isinstance(text, bytes) else text.encode("utf-8")
    with tmp.open("wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)  # the rename itself survives a power cut
    finally:
        os.close(fd)
