"""The schedule every decaying teaching aid follows: linear from its start value to 0."""

from __future__ import annotations


def decayed(start: float, progress: float, fraction: float) -> float:
    """``start`` at ``progress`` 0, falling linearly to 0 at ``progress == fraction`` (the
    share of the run, in (0, 1]) and 0 after it. ``progress``: steps done / steps of the run."""
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    return start * max(0.0, 1.0 - max(progress, 0.0) / fraction)
