"""Paired comparisons of two arms evaluated on the same held-out episodes.

Every run of a study is evaluated on the same episodes: episode ``k`` of a setting has the same
env seed for every run and arm. Part of what makes one episode easy and another hard belongs to
the episode (its traffic), not to the policy, and it is shared by both arms. :func:`stats.
difference <trainer.study.stats.difference>` resamples each arm's episodes independently, so
that shared part counts in its interval twice; here the episodes are resampled **jointly**: the
same draw of episode seeds is applied to every run of both arms, and the shared part cancels in
the difference. The training seeds of the two arms are different runs (seed 0 of one arm has
nothing in common with seed 0 of the other), so each arm's seeds are still drawn on their own.
This is the bootstrap of a crossed design, runs × episodes (Owen, "The pigeonhole bootstrap",
Ann. Appl. Stat. 2007). :data:`PAIRED_METHOD` says so in plain words for a report.

* :func:`episode_values` -- one arm's values from episode rows (``episodes.csv`` or dicts), as
  ``{training seed: {episode seed: value}}`` (training seed ``None`` for the ``llm`` reference).
* :func:`shared_episodes` -- the episode seeds two arms share, or a ValueError naming the arms.
* :func:`paired_difference` -- ``mean(a) - mean(b)`` with the paired interval; ``paired=False``
  falls back to :func:`~trainer.study.stats.difference`.
* :func:`paired_probability_of_improvement` -- P(a better than b) with the paired interval;
  ``paired=False`` falls back to :func:`~trainer.study.stats.probability_of_improvement`.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np

# The two-level bootstrap's shared pieces: same settings check, same percentile interval and
# the same P(X > Y) of pairs of per-seed values, so both methods differ only in the resampling.
from trainer.study.stats import (
    _CHUNK,
    DEFAULT_CONFIDENCE,
    DEFAULT_REPS,
    NAN_INTERVAL,
    Interval,
    _check,
    _share_better,
    difference,
    probability_of_improvement,
    to_float,
    training_seed,
)

# training seed (None: a reference without seeds) -> episode seed -> the metric's value
EpisodeValues = Mapping[int | None, Mapping[Hashable, float]]

PAIRED_METHOD = (
    "Two arms evaluated on the same held-out episodes are compared paired, by episode seed. "
    "The difference is the mean over one arm's seeds of the per-seed episode means minus the "
    "same for the other arm, every seed over the same episodes. Its interval is a 95% percentile "
    f"bootstrap with {DEFAULT_REPS:,} resamples: in each, the episode seeds are drawn with "
    "replacement once, and that same draw is applied to every run of both arms; each arm's "
    "training seeds are drawn with replacement on their own, since they are different runs; the "
    "difference is recomputed, and the interval runs from the 2.5th to the 97.5th percentile. "
    "What makes an episode easy or hard for both arms alike then cancels in the difference, "
    "which the unpaired interval (each arm's episodes drawn independently) counts as noise. The "
    "probability of improvement is the same share of pairs of per-seed values as before, with "
    "its interval from this resampling. Arms that do not share their episode seeds are not "
    "compared this way. The caveats of few seeds stand: the seed level is resampled as before."
)

_SHOWN = 5  # episode seeds named in an error, at most


def _episode_key(value: Any) -> Hashable:
    """An episode seed as an int where it is one (a CSV's ``"1000000"`` and ``1000000`` are the
    same episode), else as it is."""
    if isinstance(value, bool):
        raise TypeError(f"episode seed {value!r} is a bool, not an int")
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, str):
        try:
            return int(value.strip())
        except ValueError:
            return value.strip()
    if isinstance(value, Hashable):
        return value
    raise TypeError(f"episode seed {value!r} of type {type(value).__name__} is not hashable")


def episode_values(
    rows: Sequence[Mapping[str, Any]],
    arm: str,
    metric: str,
    *,
    arm_key: str = "arm",
    seed_key: str = "seed",
    episode_key: str = "episode_seed",
) -> dict[int | None, dict[Hashable, float]]:
    """``{training seed: {episode seed: value}}`` of ``metric`` for the rows of ``arm``.

    ``rows`` are episodes of one env and one setting (the study's ``episodes.csv`` filtered to
    them; a ValueError when the arm's rows name several ``env`` or ``setting`` values, so that
    episodes of different settings are never paired). Training seeds as
    :func:`~trainer.study.stats.training_seed` reads them (``None`` for a reference), episode
    seeds as ints where they are, values as :func:`~trainer.study.stats.to_float` reads them
    (empty: NaN). A ValueError when no row is of ``arm``, when the arm mixes rows with and
    without a training seed, or when a run has the same episode seed twice.
    """
    out: dict[int | None, dict[Hashable, float]] = {}
    places: set[tuple[Any, Any]] = set()
    arms: set[str] = set()
    for i, row in enumerate(rows):
        for key in (arm_key, seed_key, episode_key, metric):
            if key not in row:
                raise KeyError(f"row {i} has no column {key!r} (it has {sorted(row)})")
        arms.add(str(row[arm_key]))
        if str(row[arm_key]) != arm:
            continue
        places.add((row.get("env"), row.get("setting")))
        if len(places) > 1:
            raise ValueError(
                f"the rows of arm {arm!r} span several (env, setting) pairs "
                f"{sorted(places, key=str)}; pass the rows of one env and one setting"
            )
        run = out.setdefault(training_seed(row[seed_key]), {})
        episode = _episode_key(row[episode_key])
        if episode in run:
            raise ValueError(
                f"arm {arm!r} seed {training_seed(row[seed_key])} has episode seed {episode!r} "
                "twice (rows of one evaluation each, please)"
            )
        run[episode] = to_float(row[metric])
    if not out:
        raise ValueError(f"no row of arm {arm!r} (the rows have arms {sorted(arms)})")
    if None in out and len(out) > 1:
        seeds = sorted(s for s in out if s is not None)
        raise ValueError(f"arm {arm!r} mixes rows without a training seed and rows with {seeds}")
    return out


def _runs(values: EpisodeValues) -> dict[int | None, dict[Hashable, float]]:
    """The runs that have at least one value (not NaN), in training-seed order (a reference's
    ``None`` alone), their episode seeds as ints where they are; runs with none are dropped, as
    :func:`stats.seeds_then_episodes` does."""
    runs = {}
    for seed_ in sorted(values, key=lambda s: (s is None, s if s is not None else 0)):
        by_episode = {_episode_key(e): float(v) for e, v in values[seed_].items()}
        if any(not np.isnan(v) for v in by_episode.values()):
            runs[seed_] = by_episode
    return runs


def _order(episode: Hashable) -> tuple[int, Any]:
    """Sort key of episode seeds: ints by value, then anything else by its text."""
    return (0, episode) if isinstance(episode, int) else (1, str(episode))


def _few(items: Sequence[Any]) -> str:
    shown = ", ".join(repr(x) for x in items[:_SHOWN])
    return f"[{shown}{', …' if len(items) > _SHOWN else ''}] ({len(items)})"


def _seed_name(seed_: int | None) -> str:
    return "(the reference)" if seed_ is None else f"seed {seed_}"


def shared_episodes(
    a: EpisodeValues, b: EpisodeValues, *, arms: tuple[str, str] = ("a", "b")
) -> list[Hashable]:
    """The episode seeds every run of both arms was evaluated on, sorted.

    A ValueError, naming ``arms`` and the runs and episode seeds that differ, when the runs of
    the two arms were not all evaluated on one set of episode seeds (runs with no value at all
    are left out first, as in :func:`paired_difference`)."""
    runs = [(arms[0], s, set(v)) for s, v in _runs(a).items()]
    runs += [(arms[1], s, set(v)) for s, v in _runs(b).items()]
    if not runs:
        return []
    first_arm, first_seed, episodes = runs[0]
    for arm, seed_, own in runs[1:]:
        if own != episodes:
            lacks = sorted(episodes - own, key=_order)
            extra = sorted(own - episodes, key=_order)
            raise ValueError(
                f"arms {arms[0]!r} and {arms[1]!r} do not share their episode seeds, so they "
                f"cannot be compared paired: {arm!r} {_seed_name(seed_)} lacks {_few(lacks)} and "
                f"has {_few(extra)} against {first_arm!r} {_seed_name(first_seed)} (pass "
                "paired=False for the unpaired comparison)"
            )
    return sorted(
        episodes, key=lambda e: (isinstance(e, str), e if not isinstance(e, str) else 0, str(e))
    )


def _table(values: EpisodeValues, episodes: Sequence[Hashable]) -> np.ndarray:
    """(runs, episodes) of the values, NaN where a run has none."""
    runs = _runs(values)
    return np.array([[runs[s][e] for e in episodes] for s in runs], dtype=float).reshape(
        len(runs), len(episodes)
    )


def _seed_means(table: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(k, runs): each run's mean over the episodes drawn ``counts`` (k, episodes) times, NaN
    values left out (NaN when a draw has none of the run's values)."""
    present = ~np.isnan(table)
    sums = counts @ np.where(present, table, 0.0).T
    used = counts @ present.T.astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sums / used


def _nanmean_rows(values: np.ndarray) -> np.ndarray:
    present = ~np.isnan(values)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(present, values, 0.0).sum(axis=1) / present.sum(axis=1)


def _paired_replicates(
    a: np.ndarray, b: np.ndarray, reps: int, rng: np.random.Generator
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Chunks of (k, runs of a) and (k, runs of b) resampled per-seed means: in each replicate
    one draw of episodes (with replacement, as many as there are) for every run of both arms,
    then each arm's runs drawn with replacement on their own."""
    n_episodes = a.shape[1]
    chunk = max(1, _CHUNK // (n_episodes + a.shape[0] + b.shape[0]))
    for start in range(0, reps, chunk):
        k = min(chunk, reps - start)
        picks = rng.integers(0, n_episodes, size=(k, n_episodes))
        flat = (picks + n_episodes * np.arange(k)[:, None]).ravel()
        counts = np.bincount(flat, minlength=k * n_episodes).reshape(k, n_episodes).astype(float)
        drawn = []
        for table in (a, b):
            means = _seed_means(table, counts)
            which = rng.integers(0, table.shape[0], size=(k, table.shape[0]))
            drawn.append(np.take_along_axis(means, which, axis=1))
        yield drawn[0], drawn[1]


def _percentiles(point: float, replicates: np.ndarray, confidence: float) -> Interval:
    replicates = replicates[~np.isnan(replicates)]
    if not replicates.size:
        return Interval(point, float("nan"), float("nan"))
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(replicates, [tail, 100.0 - tail])
    return Interval(point, float(low), float(high))


def _unpaired(values: EpisodeValues) -> list[list[float]]:
    """Per run its values in episode-seed order: the input of the unpaired functions."""
    return [
        [v for _, v in sorted(run.items(), key=lambda kv: str(kv[0]))] for run in values.values()
    ]


def _prepared(
    a: EpisodeValues, b: EpisodeValues, arms: tuple[str, str]
) -> tuple[np.ndarray, np.ndarray] | None:
    """Both arms' (runs, shared episodes) tables, or None when an arm has no value."""
    episodes = shared_episodes(a, b, arms=arms)
    table_a, table_b = _table(a, episodes), _table(b, episodes)
    if not table_a.size or not table_b.size:
        return None
    return table_a, table_b


def paired_difference(
    a: EpisodeValues,
    b: EpisodeValues,
    *,
    arms: tuple[str, str] = ("a", "b"),
    paired: bool = True,
    reps: int = DEFAULT_REPS,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int = 0,
) -> Interval:
    """``mean(a) - mean(b)`` over runs evaluated on the same episode seeds, with a paired
    percentile bootstrap interval.

    ``a`` and ``b`` are ``{training seed: {episode seed: value}}`` (:func:`episode_values`; the
    ``llm`` reference is one run, training seed ``None``). The point is the mean over ``a``'s
    runs of each run's mean over its episodes, minus the same for ``b`` (each run weighs the
    same, as in :func:`~trainer.study.stats.seeds_then_episodes`; NaN values are left out, and
    runs with none). The interval resamples, in each of ``reps`` replicates, the episode seeds
    with replacement **once**, applied to every run of both arms, and each arm's runs with
    replacement on their own (they are different runs whatever their seed numbers), then
    recomputes the difference; it runs between the percentiles of ``confidence``.

    A ValueError naming ``arms`` when the runs were not all evaluated on one set of episode
    seeds (:func:`shared_episodes`). ``paired=False`` asks explicitly for the unpaired
    :func:`~trainer.study.stats.difference` of the same values instead (each arm's episodes
    resampled on their own; it needs no shared episodes). All NaN when an arm has no value.
    """
    _check(reps, confidence)
    if not paired:
        return difference(_unpaired(a), _unpaired(b), reps=reps, confidence=confidence, seed=seed)
    tables = _prepared(a, b, arms)
    if tables is None:
        return NAN_INTERVAL
    table_a, table_b = tables
    point = float(np.nanmean(table_a, axis=1).mean() - np.nanmean(table_b, axis=1).mean())
    rng = np.random.default_rng(seed)
    diffs = np.concatenate(
        [
            _nanmean_rows(drawn_a) - _nanmean_rows(drawn_b)
            for drawn_a, drawn_b in _paired_replicates(table_a, table_b, reps, rng)
        ]
    )
    return _percentiles(point, diffs, confidence)


def paired_probability_of_improvement(
    a: EpisodeValues,
    b: EpisodeValues,
    *,
    arms: tuple[str, str] = ("a", "b"),
    paired: bool = True,
    higher_is_better: bool = True,
    reps: int = DEFAULT_REPS,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int = 0,
) -> Interval:
    """P(X > Y) of Agarwal et al. between runs evaluated on the same episode seeds, with a
    paired percentile bootstrap interval.

    The point is that of :func:`~trainer.study.stats.probability_of_improvement`: over all
    pairs (a run of ``a``, a run of ``b``) of per-run mean scores, every run over the same
    episodes, the share in which ``a`` is better (lower, if not ``higher_is_better``), ties
    counting 1/2. The interval resamples as :func:`paired_difference` does: one draw of episode
    seeds for every run of both arms, each arm's runs drawn on their own. Same refusal when the
    episode seeds are not shared, and ``paired=False`` for the unpaired function. All NaN when
    an arm has no value.
    """
    _check(reps, confidence)
    if not paired:
        return probability_of_improvement(
            _unpaired(a),
            _unpaired(b),
            higher_is_better=higher_is_better,
            reps=reps,
            confidence=confidence,
            seed=seed,
        )
    tables = _prepared(a, b, arms)
    if tables is None:
        return NAN_INTERVAL
    table_a, table_b = tables
    sign = 1.0 if higher_is_better else -1.0
    point_a = sign * np.nanmean(table_a, axis=1)[None, :]
    point_b = sign * np.nanmean(table_b, axis=1)[None, :]
    point = float(_share_better(point_a, point_b)[0])
    rng = np.random.default_rng(seed)
    shares = []
    for drawn_a, drawn_b in _paired_replicates(table_a, table_b, reps, rng):
        share = _share_better(sign * drawn_a, sign * drawn_b)
        # A run none of whose values were drawn has no mean: that replicate has no share.
        missing = np.isnan(drawn_a).any(axis=1) | np.isnan(drawn_b).any(axis=1)
        shares.append(np.where(missing, np.nan, share))
    return _percentiles(point, np.concatenate(shares), confidence)
