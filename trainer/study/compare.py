"""The difference between two arms of one env and setting as the report shows it: **paired**
by episode seed when every run of both arms was evaluated on the same episodes
(:mod:`trainer.study.paired`), else unpaired (:mod:`trainer.study.stats`: each arm's episodes
resampled on their own), and which of the two it is."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from trainer.study.paired import (
    episode_values,
    paired_difference,
    paired_probability_of_improvement,
    shared_episodes,
)
from trainer.study.stats import Interval, difference, probability_of_improvement, to_float
from trainer.study.stats import training_seed as _training_seed


@dataclass(frozen=True)
class Comparison:
    """``a − b`` of one metric: the difference, P(a better than b), and how they were taken."""

    difference: Interval
    improvement: Interval  # P(improvement), by the metric's better direction
    paired: bool  # by episode seed (both arms on the same episodes), else unpaired


def by_seed(rows: Sequence[Mapping[str, Any]], arm: str, metric: str) -> list[list[float]]:
    """The arm's values of ``metric`` per training seed (seed order; a reference's alone)."""
    grouped: dict[int | None, list[float]] = {}
    for row in rows:
        if row["arm"] == arm:
            grouped.setdefault(_training_seed(row["seed"]), []).append(to_float(row[metric]))
    return [grouped[s] for s in sorted(grouped, key=lambda s: -1 if s is None else s)]


def is_paired(rows: Sequence[Mapping[str, Any]], a: str, b: str) -> bool:
    """Whether every run of ``a`` and of ``b`` among ``rows`` (one env and setting) has the same
    episode seeds (the rows must have them)."""
    if not rows or any("episode_seed" not in row for row in rows):
        return False
    try:  # the episode seeds as the values: only which runs have which episodes matters
        values = [episode_values(rows, arm, "episode_seed") for arm in (a, b)]
        shared_episodes(*values, arms=(a, b))
    except ValueError:
        return False
    return True


def compare(
    rows: Sequence[Mapping[str, Any]],
    a: str,
    b: str,
    metric: str,
    *,
    higher_is_better: bool = True,
    paired: bool | None = None,
) -> Comparison:
    """``a − b`` of ``metric`` over ``rows`` (the episodes of one env and setting): paired
    when both arms share their episode seeds (``paired``: None to find out, or said), else
    unpaired. Each interval all NaN when an arm has no value."""
    if paired is None:
        paired = is_paired(rows, a, b)
    if not paired:
        va, vb = by_seed(rows, a, metric), by_seed(rows, b, metric)
        return Comparison(
            difference(va, vb),
            probability_of_improvement(va, vb, higher_is_better=higher_is_better),
            paired=False,
        )
    ea, eb = episode_values(rows, a, metric), episode_values(rows, b, metric)
    return Comparison(
        paired_difference(ea, eb, arms=(a, b)),
        paired_probability_of_improvement(ea, eb, arms=(a, b), higher_is_better=higher_is_better),
        paired=True,
    )
