"""Statistics of a study, reported the way Agarwal et al. (NeurIPS 2021) ask RL results to be.

The data are per-episode values grouped by training seed. An arm's value is the mean over its
seeds of the per-seed episode means (each seed weighs the same, however many episodes it has);
its interval is a two-level percentile bootstrap: resample the seeds with replacement, then the
episodes within each drawn seed with replacement. :data:`METHOD` says so in plain words for the
report. Only numpy: the resampling is vectorized over the replicates.

* :func:`seeds_then_episodes` -- an arm's mean and interval; :func:`over_episodes` -- the same for
  a reference without training seeds (the ``llm`` arm: one policy), resampling episodes only.
* :func:`difference` -- ``mean(a) - mean(b)``, each arm resampled independently.
* :func:`probability_of_improvement` -- P(a better than b) over pairs of per-seed values.
* :func:`arm_stats` -- one :class:`ArmStat` per arm from episode rows (dicts or CSV rows).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT_REPS = 10_000  # bootstrap replicates
DEFAULT_CONFIDENCE = 0.95
_CHUNK = 4_000_000  # most resampled values held at once (x 8 bytes, x ~3 arrays)

METRICS: dict[str, tuple[str, bool]] = {  # episode column -> (label with unit, higher is better)
    "success": ("success rate [0-1]", True),
    "crashed": ("collision rate [0-1]", False),
    "mean_speed": ("mean speed [m/s]", True),
    "env_return": ("env return [sum of env reward]", True),
    "lane_changes_per_min": ("lane changes [1/min]", False),
    "flips_per_min": ("FASTER<->SLOWER flips [1/min]", False),
    "agreement": ("agreement with the teacher [0-1]", True),
}

METHOD = (
    "Each arm is trained with several seeds and every trained model is evaluated on the same "
    "held-out episodes. For each seed the metric is averaged over its episodes; the arm's value is "
    "the mean of these per-seed values, each seed weighing the same, and the per-seed values are "
    "shown beside it. The interval is a 95% percentile bootstrap with "
    f"{DEFAULT_REPS:,} resamples in two levels: draw the seeds with replacement, then, within each "
    "drawn seed, its episodes with replacement, and recompute the mean; the interval runs from the "
    "2.5th to the 97.5th percentile of those means. The llm reference is one fixed policy without "
    "training seeds, so its interval resamples its episodes only. A difference between two arms "
    "resamples each arm independently in the same way. The probability of improvement "
    "(Agarwal et al., 2021) is the share of pairs (a seed of one arm, a seed of the other) in "
    "which the first arm's per-seed value is better, ties counting one half, with its interval "
    "from the same resampling. With 3 to 5 seeds these intervals are wide and only approximate: "
    "a percentile bootstrap over so few seeds tends to be too narrow when seeds really differ "
    "(it then covers the true value less often than 95% of the time), and too wide when they do "
    "not (the episode noise is counted at both levels). An interval that barely excludes zero is "
    "weak evidence, and one that includes zero does not show that the arms are equal."
)


@dataclass(frozen=True)
class Interval:
    """A point estimate and its bootstrap interval (all NaN when there were no data)."""

    point: float
    low: float
    high: float

    def __str__(self) -> str:
        return self.format()

    def format(self, spec: str = ".2f") -> str:
        """``"0.62 [0.51, 0.70]"`` with the given format spec (``".0%"``: ``"62% [51%, 70%]"``);
        ``"n/a"`` without data."""
        if math.isnan(self.point):
            return "n/a"
        return f"{self.point:{spec}} [{self.low:{spec}}, {self.high:{spec}}]"

    def contains(self, value: float) -> bool:
        return self.low <= value <= self.high

    @property
    def excludes_zero(self) -> bool:
        return not math.isnan(self.point) and not self.contains(0.0)


NAN_INTERVAL = Interval(math.nan, math.nan, math.nan)


def _clean(values_by_seed: Sequence[Sequence[float]]) -> list[np.ndarray]:
    """The seeds' values as float arrays without NaN; seeds left with no value dropped."""
    seeds = []
    for values in values_by_seed:
        array = np.asarray(values, dtype=float).ravel()
        array = array[~np.isnan(array)]
        if array.size:
            seeds.append(array)
    return seeds


def _check(reps: int, confidence: float) -> None:
    if not isinstance(reps, int) or reps < 1:
        raise ValueError(f"reps must be a positive int, got {reps!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie strictly between 0 and 1, got {confidence!r}")


def _point(seeds: list[np.ndarray]) -> float:
    return float(np.mean([s.mean() for s in seeds]))


def _resampled_seed_means(
    seeds: list[np.ndarray], reps: int, rng: np.random.Generator
) -> np.ndarray:
    """(reps, n_seeds): in each replicate, seeds drawn with replacement, then each drawn seed's
    episodes drawn with replacement (as many as it has), and their mean."""
    n_seeds = len(seeds)
    counts = np.array([s.size for s in seeds])
    width = int(counts.max())
    table = np.zeros((n_seeds, width))
    for i, s in enumerate(seeds):
        table[i, : s.size] = s
    out = np.empty((reps, n_seeds))
    chunk = max(1, _CHUNK // (n_seeds * width))
    for start in range(0, reps, chunk):
        k = min(chunk, reps - start)
        drawn = rng.integers(0, n_seeds, size=(k, n_seeds))  # which seed fills each slot
        n = counts[drawn]  # (k, n_seeds) episodes of the drawn seed
        # Episode indices uniform in [0, n) of the drawn seed; slots past n are masked out.
        picks = (rng.random((k, n_seeds, width)) * n[..., None]).astype(np.intp)
        values = table[drawn[..., None], picks]
        used = np.arange(width) < n[..., None]
        out[start : start + k] = np.where(used, values, 0.0).sum(axis=-1) / n
    return out


def _interval(point: float, replicates: np.ndarray, confidence: float) -> Interval:
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(replicates, [tail, 100.0 - tail])
    return Interval(point, float(low), float(high))


def seeds_then_episodes(
    values_by_seed: Sequence[Sequence[float]],
    *,
    reps: int = DEFAULT_REPS,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int = 0,
) -> Interval:
    """Mean over seeds of the per-seed episode means, with a two-level percentile bootstrap
    interval (seeds with replacement, then episodes within each drawn seed).

    NaN values are dropped first, then seeds with no value. With one seed left this is the
    episode-level interval of that seed (:func:`over_episodes`); with none, all NaN.
    """
    _check(reps, confidence)
    seeds = _clean(values_by_seed)
    if not seeds:
        return NAN_INTERVAL
    rng = np.random.default_rng(seed)
    means = _resampled_seed_means(seeds, reps, rng).mean(axis=1)
    return _interval(_point(seeds), means, confidence)


def ratio_of_sums(
    numerators_by_seed: Sequence[Sequence[float]],
    denominators_by_seed: Sequence[Sequence[float]],
    *,
    reps: int = DEFAULT_REPS,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int = 0,
) -> tuple[list[float], Interval]:
    """Per seed the ratio of its episodes' sums, ``sum(numerators) / sum(denominators)``, and
    the mean over seeds of those ratios with the two-level percentile bootstrap interval of
    :func:`seeds_then_episodes` (seeds with replacement, then episodes within each drawn seed,
    each drawn episode's numerator and denominator together). A decision-weighted mean per run:
    numerators ``mean_speed x decisions``, denominators ``decisions``, as ``trainer.evaluate``'s
    summary speed averages over all decisions. Episodes with a NaN numerator or a denominator
    that is not positive are dropped, then seeds with none (their ratio NaN in the list)."""
    _check(reps, confidence)
    if len(numerators_by_seed) != len(denominators_by_seed):
        raise ValueError("numerators and denominators must have one sequence per seed each")
    seeds: list[tuple[np.ndarray, np.ndarray]] = []
    ratios = []
    for nums, dens in zip(numerators_by_seed, denominators_by_seed, strict=True):
        n, d = np.asarray(nums, dtype=float).ravel(), np.asarray(dens, dtype=float).ravel()
        if n.shape != d.shape:
            raise ValueError(f"a seed has {n.size} numerators and {d.size} denominators")
        keep = ~np.isnan(n) & (d > 0)
        n, d = n[keep], d[keep]
        ratios.append(float(n.sum() / d.sum()) if n.size else math.nan)
        if n.size:
            seeds.append((n, d))
    if not seeds:
        return ratios, NAN_INTERVAL
    rng = np.random.default_rng(seed)
    counts = np.array([n.size for n, _ in seeds])
    width = int(counts.max())
    nums_table, dens_table = np.zeros((len(seeds), width)), np.zeros((len(seeds), width))
    for i, (n, d) in enumerate(seeds):
        nums_table[i, : n.size], dens_table[i, : d.size] = n, d
    out = np.empty(reps)
    chunk = max(1, _CHUNK // (len(seeds) * width))
    for start in range(0, reps, chunk):
        k = min(chunk, reps - start)
        drawn = rng.integers(0, len(seeds), size=(k, len(seeds)))
        picks = (rng.random((k, len(seeds), width)) * counts[drawn][..., None]).astype(np.intp)
        used = np.arange(width) < counts[drawn][..., None]
        num = np.where(used, nums_table[drawn[..., None], picks], 0.0).sum(axis=-1)
        den = np.where(used, dens_table[drawn[..., None], picks], 0.0).sum(axis=-1)
        out[start : start + k] = (num / den).mean(axis=1)
    point = float(np.mean([n.sum() / d.sum() for n, d in seeds]))
    return ratios, _interval(point, out, confidence)


def over_episodes(
    values: Sequence[float],
    *,
    reps: int = DEFAULT_REPS,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int = 0,
) -> Interval:
    """Mean of the episodes with a plain percentile bootstrap interval: one policy, no seeds."""
    return seeds_then_episodes([values], reps=reps, confidence=confidence, seed=seed)


def difference(
    a_by_seed: Sequence[Sequence[float]],
    b_by_seed: Sequence[Sequence[float]],
    *,
    reps: int = DEFAULT_REPS,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int = 0,
) -> Interval:
    """``mean(a) - mean(b)`` (each as in :func:`seeds_then_episodes`), each arm resampled
    two-level and independently of the other. All NaN when an arm has no value."""
    _check(reps, confidence)
    a, b = _clean(a_by_seed), _clean(b_by_seed)
    if not a or not b:
        return NAN_INTERVAL
    rng = np.random.default_rng(seed)
    diffs = _resampled_seed_means(a, reps, rng).mean(axis=1) - _resampled_seed_means(
        b, reps, rng
    ).mean(axis=1)
    return _interval(_point(a) - _point(b), diffs, confidence)


def _share_better(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per row: the share of pairs (a_i, b_j) with a_i > b_j, ties counting 1/2."""
    left, right = a[:, :, None], b[:, None, :]
    return ((left > right) + 0.5 * (left == right)).mean(axis=(1, 2))


def probability_of_improvement(
    a_by_seed: Sequence[Sequence[float]],
    b_by_seed: Sequence[Sequence[float]],
    *,
    higher_is_better: bool = True,
    reps: int = DEFAULT_REPS,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int = 0,
) -> Interval:
    """P(X > Y) of Agarwal et al.: over all pairs (a seed of ``a``, a seed of ``b``) of per-seed
    mean scores, the share in which ``a`` is better (lower, if not ``higher_is_better``), ties
    counting 1/2. Interval: each arm's seeds (and episodes within them) resampled as in
    :func:`seeds_then_episodes`. All NaN when an arm has no value."""
    _check(reps, confidence)
    a, b = _clean(a_by_seed), _clean(b_by_seed)
    if not a or not b:
        return NAN_INTERVAL
    sign = 1.0 if higher_is_better else -1.0
    point_a = sign * np.array([[s.mean() for s in a]])
    point_b = sign * np.array([[s.mean() for s in b]])
    rng = np.random.default_rng(seed)
    boot_a = sign * _resampled_seed_means(a, reps, rng)
    boot_b = sign * _resampled_seed_means(b, reps, rng)
    point = float(_share_better(point_a, point_b)[0])
    return _interval(point, _share_better(boot_a, boot_b), confidence)


@dataclass(frozen=True)
class ArmStat:
    """One metric of one arm: the per-seed means first, then the mean and its interval."""

    arm: str
    metric: str  # an episode column, e.g. a key of METRICS
    per_seed: dict[int, float]  # training seed -> mean over its episodes; {} for a reference
    interval: Interval  # seeds_then_episodes, or over_episodes for a reference
    episodes: int  # episode values used (NaN excluded), all seeds together

    @property
    def is_reference(self) -> bool:
        """True for an arm without training seeds (the ``llm`` reference)."""
        return not self.per_seed


_TRUE, _FALSE = {"true", "yes"}, {"false", "no"}


def to_float(value: Any) -> float:
    """A metric cell as float: bools and numbers as they are, ``None`` and ``""`` as NaN, and the
    strings a CSV holds (``"True"``, ``"False"``, ``"0.25"``, ``"nan"``) parsed."""
    if value is None:
        return math.nan
    if isinstance(value, bool | int | float | np.integer | np.floating | np.bool_):
        return float(value)
    if isinstance(value, str):
        text = value.strip()
        if not text:
            return math.nan
        if text.lower() in _TRUE:
            return 1.0
        if text.lower() in _FALSE:
            return 0.0
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"metric value {value!r} is not a number or a bool") from None
    raise TypeError(f"metric value {value!r} of type {type(value).__name__} is not a number")


def training_seed(value: Any) -> int | None:
    """A row's training seed as int, or None for a reference (``None``, ``""``, ``"None"``,
    ``-1`` or ``"-1"``)."""
    if value is None or (isinstance(value, str) and value.strip() in ("", "None", "none")):
        return None
    if isinstance(value, bool):
        raise TypeError(f"training seed {value!r} is a bool, not an int")
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    try:
        number = int(value)
    except (TypeError, ValueError):
        raise ValueError(f"training seed {value!r} is not an int") from None
    return None if number == -1 else number


def arm_stats(
    rows: Sequence[Mapping[str, Any]],
    metric: str,
    *,
    arm_key: str = "arm",
    seed_key: str = "seed",
    reps: int = DEFAULT_REPS,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int = 0,
) -> list[ArmStat]:
    """One :class:`ArmStat` of ``metric`` per arm, in the order the arms first appear.

    ``rows`` are episodes (dicts, or ``csv.DictReader`` rows) with the arm, the training seed and
    the metric column. An arm whose rows all have no training seed (see :func:`training_seed`)
    is a reference: its interval is :func:`over_episodes`, and ``per_seed`` is empty.
    """
    grouped: dict[str, dict[int | None, list[float]]] = {}
    for i, row in enumerate(rows):
        for key in (arm_key, seed_key, metric):
            if key not in row:
                raise KeyError(f"row {i} has no column {key!r} (it has {sorted(row)})")
        by_seed = grouped.setdefault(str(row[arm_key]), {})
        by_seed.setdefault(training_seed(row[seed_key]), []).append(to_float(row[metric]))
    same: dict[str, Any] = {"reps": reps, "confidence": confidence, "seed": seed}
    stats = []
    for arm, by_seed in grouped.items():
        used = sum(int(np.count_nonzero(~np.isnan(v))) for v in by_seed.values())
        if None in by_seed:
            if len(by_seed) > 1:
                seeds = sorted(s for s in by_seed if s is not None)
                raise ValueError(
                    f"arm {arm!r} mixes rows without a training seed and rows with seeds {seeds}"
                )
            stats.append(ArmStat(arm, metric, {}, over_episodes(by_seed[None], **same), used))
            continue
        seeded = {s: v for s, v in by_seed.items() if s is not None}
        ordered = {s: seeded[s] for s in sorted(seeded)}
        per_seed = {s: _nanmean(v) for s, v in ordered.items()}
        interval = seeds_then_episodes(list(ordered.values()), **same)
        stats.append(ArmStat(arm, metric, per_seed, interval, used))
    return stats


def _nanmean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else math.nan
