"""One row of the summary table at the top of BENCHMARKS.md."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Row:
    figure: str
    measured: str
    baseline: str
    target: str
    met: bool | None  # None: no target, or not measured
    source: str  # the result file's name, or "" when not run


def spread(rounds: list[float]) -> str:
    """``median of 3 rounds, 0.73–0.86``: how a figure measured in rounds varied."""
    return f"median of {len(rounds)} rounds, {min(rounds):.2f}–{max(rounds):.2f}"
