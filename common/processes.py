"""Child processes that end with the process that started them (Linux's PR_SET_PDEATHSIG)."""

from __future__ import annotations

import ctypes
import signal
import sys

__all__ = ["die_with_parent"]

# Loaded here, not in the forked child: a child must not import or load libraries before exec.
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None
_PR_SET_PDEATHSIG = 1


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """In a child before exec (Linux): send it ``sig`` when the process that started it dies,
    even by SIGKILL, so that no worker, oracle or server outlives a killed supervisor. Linux
    ties this to the starting thread: start the child from a thread that outlives it.
    Elsewhere: nothing."""
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, sig)
