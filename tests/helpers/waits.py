"""Waiting for a condition with a deadline, instead of a fixed sleep standing in for it.

A fixed sleep is a guess at how long another process, thread or deferred write takes: too short
on a loaded machine (a test that fails once a run), needlessly long everywhere else.
:func:`wait_for` asks the condition itself until it holds, and fails naming what it waited for.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

__all__ = ["wait_for"]

T = TypeVar("T")


def wait_for(condition: Callable[[], T], *, what: str, timeout: float, poll: float = 0.05) -> T:
    """``condition()``'s first true value, asked every ``poll`` seconds; AssertionError naming
    ``what`` (and the last value seen) when it is not true within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"not true after {timeout:g} s: {what} (last: {value!r})")
        time.sleep(poll)
