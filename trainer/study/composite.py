"""Composite episode metrics, declared before the runs that use them.

**Success at speed** (declared for the teaching study, RESULTS.md Q5, before its runs): an
episode succeeds at speed when it has no collision and its mean speed is at least
:data:`SPEED_RATIO` (0.9) times the teacher's mean speed over the same test episodes. A policy
cannot then score by crawling (the roundabout's `rl` seed 1 never crashed at 2.4 m/s).

Precisely, for one env and one setting: the *teacher's mean speed* is the mean, over the
reference's episodes (``arm == "llm"``: the teacher driving itself, one policy, one row per
episode seed), of each episode's ``mean_speed`` column (``trainer.evaluate``'s per-episode value:
the ego speed after each decision, averaged over that episode's decisions), every episode
weighing the same. It is not ``trainer.evaluate``'s summary speed, which averages over all
decisions of all episodes, so that long episodes weigh more. An episode of any arm in that env
and setting succeeds at speed (``1``) when its ``crashed`` is false and its ``mean_speed`` is at
least ``SPEED_RATIO`` times that mean, else ``0``. Every run must have been evaluated on exactly
the reference's episode seeds, so that the threshold is the teacher's over the same episodes.

* :func:`teacher_mean_speeds` -- the reference's mean speed per (env, setting).
* :func:`mark_success_at_speed` -- episode rows with their ``success_at_speed`` (0/1) added.
* :func:`metric_info` -- the label and direction of a report metric, this one's included.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Mapping, Sequence
from typing import Any

from trainer.study.stats import METRICS, to_float, training_seed

SUCCESS_AT_SPEED = "success_at_speed"  # the column mark_success_at_speed adds
METRIC = ("success at speed [0-1]", True)  # label with unit, higher is better (as stats.METRICS)
SPEED_RATIO = 0.9  # [-] of the teacher's mean speed over the same episodes
REFERENCE_ARM = "llm"  # the teacher driving itself
DEFINITION = (  # for a report
    f"Success at speed (declared before the teaching study's runs): an episode succeeds at "
    f"speed when it has no collision and its mean speed is at least {SPEED_RATIO:g} times the "
    "teacher's mean speed over the same episodes (the mean of the llm reference's per-episode "
    "mean speeds in that env, setting and shield); it is shown wherever the llm reference drove "
    "the same episodes."
)


def metric_info(metric: str) -> tuple[str, bool]:
    """(label with unit, higher is better) of a report metric (:data:`~trainer.study.stats.
    METRICS`) or of success at speed; KeyError for another."""
    if metric == SUCCESS_AT_SPEED:
        return METRIC
    return METRICS[metric]


Place = tuple[Any, Any]  # (env, setting); None for a column the rows do not have


def _place(row: Mapping[str, Any]) -> Place:
    return row.get("env"), row.get("setting")


def _episode(row: Mapping[str, Any], i: int) -> Hashable:
    """The row's episode seed, as an int where it is one (a CSV holds ``"1000000"``)."""
    if "episode_seed" not in row:
        raise KeyError(f"row {i} has no column 'episode_seed' (it has {sorted(row)})")
    value = row["episode_seed"]
    try:
        return int(value)
    except (TypeError, ValueError):
        return str(value)


def _number(row: Mapping[str, Any], key: str, i: int) -> float:
    if key not in row:
        raise KeyError(f"row {i} has no column {key!r} (it has {sorted(row)})")
    value = to_float(row[key])
    if math.isnan(value):
        raise ValueError(f"row {i} ({_name(row)}) has no {key} ({row[key]!r})")
    return value


def _name(row: Mapping[str, Any]) -> str:
    env, setting = _place(row)
    return f"arm {row.get('arm')!r} seed {row.get('seed')!r} in {env!r}/{setting!r}"


def _reference_speeds(
    reference_rows: Sequence[Mapping[str, Any]],
) -> dict[Place, dict[Hashable, float]]:
    speeds: dict[Place, dict[Hashable, float]] = {}
    for i, row in enumerate(reference_rows):
        episodes = speeds.setdefault(_place(row), {})
        episode = _episode(row, i)
        if episode in episodes:
            raise ValueError(
                f"the reference has episode seed {episode!r} twice in {_place(row)}: one policy, "
                "one row per episode"
            )
        episodes[episode] = _number(row, "mean_speed", i)
    return speeds


def teacher_mean_speeds(reference_rows: Sequence[Mapping[str, Any]]) -> dict[Place, float]:
    """Per (env, setting): the mean over the reference's episodes of their per-episode
    ``mean_speed`` [m/s], each episode weighing the same. A ValueError when an episode seed
    appears twice in one setting or a speed is missing."""
    return {
        place: sum(by_episode.values()) / len(by_episode)
        for place, by_episode in _reference_speeds(reference_rows).items()
    }


def mark_success_at_speed(
    rows: Sequence[Mapping[str, Any]],
    reference_rows: Sequence[Mapping[str, Any]] | None = None,
    *,
    reference_arm: str = REFERENCE_ARM,
    ratio: float = SPEED_RATIO,
) -> list[dict[str, Any]]:
    """Copies of ``rows`` (in their order) with ``success_at_speed``: ``1`` when the episode has
    no collision (``crashed`` false) and its ``mean_speed`` is at least ``ratio`` times the
    teacher's mean speed over the same test episodes (:func:`teacher_mean_speeds` of its env and
    setting), else ``0``.

    ``rows`` are episode rows as the study's ``episodes.csv`` has them (``env``, ``setting``,
    ``arm``, ``seed``, ``episode_seed``, ``crashed``, ``mean_speed``; CSV strings or Python
    values), of any arms. The reference is ``reference_rows`` or, when None, the rows of
    ``reference_arm`` among ``rows``; its own rows are marked too, against its own mean. A
    ValueError when a row's env and setting have no reference, when a run (arm and training
    seed) was not evaluated on exactly the reference's episode seeds, or when a ``crashed`` or
    ``mean_speed`` is missing.
    """
    if not 0.0 < ratio:
        raise ValueError(f"ratio must be positive, got {ratio!r}")
    if reference_rows is None:
        reference_rows = [row for row in rows if str(row.get("arm")) == reference_arm]
    reference = _reference_speeds(reference_rows)
    thresholds = {
        place: ratio * sum(by_episode.values()) / len(by_episode)
        for place, by_episode in reference.items()
    }
    runs: dict[tuple[Place, str, int | None], set[Hashable]] = {}
    marked = []
    for i, row in enumerate(rows):
        place = _place(row)
        if place not in thresholds:
            raise ValueError(
                f"row {i} ({_name(row)}): no reference episodes of arm {reference_arm!r} in "
                f"(env, setting) {place} (the reference has {sorted(thresholds, key=str)})"
            )
        run = (place, str(row.get("arm")), training_seed(row.get("seed")))
        episode = _episode(row, i)
        if episode in runs.setdefault(run, set()):
            raise ValueError(f"row {i} ({_name(row)}) has episode seed {episode!r} twice")
        runs[run].add(episode)
        crashed = _number(row, "crashed", i) != 0.0
        speed = _number(row, "mean_speed", i)
        marked.append({**row, SUCCESS_AT_SPEED: int(not crashed and speed >= thresholds[place])})
    for (place, arm, seed_), episodes in runs.items():
        expected = set(reference[place])
        if episodes != expected:
            lacks = sorted(map(str, expected - episodes))
            extra = sorted(map(str, episodes - expected))
            raise ValueError(
                f"arm {arm!r} seed {seed_} in {place} was not evaluated on the reference's "
                f"episodes: it lacks {lacks[:5]} ({len(lacks)}) and has {extra[:5]} "
                f"({len(extra)}) that the reference has not"
            )
    return marked
