"""The choice of a study: which arm goes on to confirmation, by a score declared in the study
file before the runs and measured on validation episodes apart from the test episodes.

    [choice]
    score = "success_at_speed"     # or a metric of the report (trainer.study.stats.METRICS)
    setting = "dilu"               # the env setting of the validation episodes: train, dilu
    episodes = 50                  # validation episodes per run
    seed0 = 1300000                # their seeds: seed0 + k, apart from every test setting's
    among = ["rl+llm", "rl+dqfd"]  # the candidate arms (default: every arm of the study)
    confirm_seeds = [3, 4]         # the chosen arm's further runs
    also_test = ["rl+llm", "rl+placebo"]  # screening arms also tested (default: none)

An arm's score is the mean over its screening runs (its seeds of the grid) of each run's mean
over the validation episodes (:func:`per_seed_scores`; for ``success_at_speed`` every episode
marked against the ``llm`` reference's mean speed over the same validation episodes,
:func:`trainer.study.composite.mark_success_at_speed`). The best candidate by the score's
direction wins, ties to the first in the study's ``arms`` order (:func:`best`). The choice is
written once to ``<out>/choice.json`` (:class:`Choice`) and never recomputed; a study file
whose ``[choice]`` changed since is refused (:func:`check_declared`). The phases that use it
are in :mod:`trainer.study.confirmation`.

The test episodes are for the chosen arm's runs (its screening and confirmation runs), the
references and the ``llm`` reference; the other screening arms are reported on their
validation figures. ``also_test`` names screening arms whose screening runs are tested too,
like the chosen arm's (every test setting, with and without the shield), for comparisons the
study declares before the runs are evaluated: the teaching study's ``rl+llm − rl+placebo`` in
the training setting as well as DiLu's. It takes no part in the choice, and a run of an arm
that is both chosen and named there is tested once. Declared like the rest of ``[choice]``: a
study file whose ``also_test`` changed after the choice was made is refused (an empty one is
left out of ``choice.json``'s declaration, as before the key existed).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from trainer.arms import REFERENCE
from trainer.study import composite
from trainer.study.errors import StudyError
from trainer.study.grid import SETTINGS
from trainer.study.stats import METRICS, to_float, training_seed

CHOICE_JSON = "choice.json"  # in the study directory
_KEYS = {"score", "setting", "episodes", "seed0", "among", "confirm_seeds", "also_test"}
MIN_SEED0 = 10_000  # episode seeds below it are the training episodes' (reset(seed=seed))


def definition(score: str) -> str:
    """The score in words, for ``choice.json`` and the report."""
    if score == composite.SUCCESS_AT_SPEED:
        return (
            "success at speed: per validation episode 1 when it has no collision and its mean "
            f"speed is at least {composite.SPEED_RATIO:g} x the teacher's (the llm reference's) "
            "mean of per-episode mean speeds over the same validation episodes, else 0; per "
            "run the mean over its episodes; per arm the mean over its runs (trainer.study."
            "composite)"
        )
    label, higher = METRICS[score]
    return (
        f"{label}: per run the mean over its validation episodes; per arm the mean over its "
        f"runs; {'higher' if higher else 'lower'} is better"
    )


@dataclass(frozen=True)
class ChoiceSpec:
    """A study file's ``[choice]``, resolved (``among`` filled in)."""

    env: str  # the study's env (a study with a choice has one)
    episodes: int  # validation episodes per run
    seed0: int  # validation episode k is reset(seed=seed0 + k)
    among: tuple[str, ...]  # the candidate arms, in the study's arms order
    confirm_seeds: tuple[int, ...]  # the chosen arm's further runs
    score: str = composite.SUCCESS_AT_SPEED  # an episode column of the report
    setting: str = "dilu"  # of trainer.study.grid.SETTINGS
    also_test: tuple[str, ...] = ()  # screening arms tested too, in the study's arms order

    @property
    def tag(self) -> str:
        """The validation episodes' setting in ``episodes.csv`` and under ``eval/``."""
        return f"val-{self.setting}"

    @property
    def higher_is_better(self) -> bool:
        return composite.metric_info(self.score)[1]

    def declared(self) -> dict[str, Any]:
        """What ``choice.json`` records of it, to refuse a changed ``[choice]`` later."""
        data = dataclasses.asdict(self)
        if not self.also_test:  # as a choice.json written before the key existed has it
            del data["also_test"]
        return {k: list(v) if isinstance(v, tuple) else v for k, v in data.items()}


def _int(where: str, value: Any, low: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < low:
        raise StudyError(f"{where} must be an integer >= {low}, got {value!r}")
    return value


def parse(
    table: Any,
    *,
    arms: Sequence[str],
    seeds: Mapping[str, Sequence[int]],
    envs: Sequence[str],
    test_seeds: Mapping[str, range],
    reference: bool,
    prompts: bool,
) -> ChoiceSpec:
    """The :class:`ChoiceSpec` of a study file's ``[choice]`` table: ``arms`` the study's,
    ``seeds`` each arm's screening seeds, ``test_seeds`` each test setting's episode seeds
    (their union must not meet the validation episodes'); raises StudyError naming the key."""
    if not isinstance(table, dict):
        raise StudyError(f"[choice] must be a table, got {table!r}")
    unknown = sorted(set(table) - _KEYS)
    if unknown:
        raise StudyError(f"[choice]: unknown key(s) {unknown}; known: {sorted(_KEYS)}")
    missing = sorted({"episodes", "seed0", "confirm_seeds"} - set(table))
    if missing:
        raise StudyError(f"[choice] needs {missing} (declared before the runs)")
    if len(envs) != 1 or prompts:
        raise StudyError(
            f"[choice] is for a study of one env and no prompt variants (envs {list(envs)})"
        )
    score = table.get("score", composite.SUCCESS_AT_SPEED)
    if score != composite.SUCCESS_AT_SPEED and score not in METRICS:
        raise StudyError(
            f"[choice] score {score!r}: choose {composite.SUCCESS_AT_SPEED!r} or a metric of "
            f"the report ({', '.join(METRICS)})"
        )
    if score == composite.SUCCESS_AT_SPEED and not reference:
        raise StudyError(f"[choice] score {score!r} needs the llm reference (reference = true)")
    setting = table.get("setting", "dilu")
    if setting not in SETTINGS:
        raise StudyError(f"[choice] setting {setting!r}: choose among {list(SETTINGS)}")
    if setting == "dilu" and envs[0] != "highway":
        raise StudyError("[choice] setting 'dilu' is a highway setting")
    episodes = _int("[choice] episodes", table["episodes"], 1)
    seed0 = _int("[choice] seed0", table["seed0"], MIN_SEED0)
    validation = range(seed0, seed0 + episodes)
    for name, used in test_seeds.items():
        if used and validation.start < used.stop and used.start < validation.stop:
            raise StudyError(
                f"[choice] seed0 {seed0}: its validation episodes {validation.start}.."
                f"{validation.stop - 1} overlap the test setting {name!r}'s episodes "
                f"{used.start}..{used.stop - 1} ([evaluation] seed0 + i*100000 + k)"
            )
    among = _screened_arms("among", table.get("among", list(arms)), arms, seeds, envs[0])
    if not among:
        raise StudyError("[choice] among must be a list of distinct arms, got []")
    confirm = table["confirm_seeds"]
    if not isinstance(confirm, list) or not confirm:
        raise StudyError(f"[choice] confirm_seeds must be distinct integers, got {confirm!r}")
    for seed in confirm:
        _int("[choice] confirm_seeds", seed, 0)
    if len(set(confirm)) != len(confirm):
        raise StudyError(f"[choice] confirm_seeds must be distinct integers, got {confirm!r}")
    also = _screened_arms("also_test", table.get("also_test", []), arms, seeds, envs[0])
    for arm in among:
        taken = sorted(set(confirm) & set(seeds.get(arm, ())))
        if taken:
            raise StudyError(
                f"[choice] confirm_seeds {taken} are screening seeds of candidate {arm}: a "
                "confirmation run is a new seed"
            )
    return ChoiceSpec(
        env=envs[0],
        episodes=episodes,
        seed0=seed0,
        among=among,
        confirm_seeds=tuple(confirm),
        score=score,
        setting=setting,
        also_test=also,
    )


def _screened_arms(
    key: str, value: Any, arms: Sequence[str], seeds: Mapping[str, Sequence[int]], env: str
) -> tuple[str, ...]:
    """A ``[choice]`` list of arms (``among``, ``also_test``): distinct names of the study's
    arms, each with screening runs in ``env``; returned in the study's ``arms`` order. Raises
    StudyError naming ``key`` and what is wrong."""
    names = value if isinstance(value, list) else None
    if names is None or not all(isinstance(a, str) for a in names) or len(set(names)) < len(names):
        raise StudyError(f"[choice] {key} must be a list of distinct arms, got {value!r}")
    bad = [a for a in names if a not in arms]
    if bad:
        raise StudyError(f"[choice] {key} {bad}: not arms of the study {list(arms)}")
    idle = [a for a in names if not seeds.get(a)]
    if idle:
        raise StudyError(f"[choice] {key} {idle}: no screening runs of theirs in {env}")
    return tuple(a for a in arms if a in names)


def per_seed_scores(rows: Sequence[Mapping[str, Any]], score: str) -> dict[str, dict[int, float]]:
    """arm -> training seed -> the run's mean ``score`` over its validation episodes, from the
    episode rows of one env and validation setting (the ``llm`` reference's among them, which
    the success at speed is marked against, and which is not scored itself)."""
    if score == composite.SUCCESS_AT_SPEED:
        try:
            rows = composite.mark_success_at_speed(rows)
        except ValueError as exc:
            raise StudyError(f"the validation episodes cannot be scored: {exc}") from exc
    values: dict[str, dict[int, list[float]]] = {}
    for row in rows:
        arm, seed = str(row["arm"]), training_seed(row["seed"])
        if arm == REFERENCE or seed is None:
            continue
        values.setdefault(arm, {}).setdefault(seed, []).append(to_float(row[score]))
    return {
        arm: {seed: _mean(by_seed[seed]) for seed in sorted(by_seed)}
        for arm, by_seed in values.items()
    }


def _mean(values: Sequence[float]) -> float:
    known = [v for v in values if not math.isnan(v)]
    return sum(known) / len(known) if known else math.nan


def means(scores: Mapping[str, Mapping[int, float]]) -> dict[str, float]:
    """arm -> the mean over its runs of their scores (each run weighing the same)."""
    return {arm: _mean(list(per_seed.values())) for arm, per_seed in scores.items()}


def best(
    scores: Mapping[str, Mapping[int, float]],
    among: Sequence[str],
    *,
    higher_is_better: bool = True,
) -> str:
    """The arm of ``among`` (in order) with the best mean score; a tie goes to the first.
    A StudyError when a candidate has no score or none is a number."""
    means_ = means(scores)
    missing = [a for a in among if a not in means_ or math.isnan(means_[a])]
    if missing:
        raise StudyError(f"the choice has no validation score of {missing}")
    sign = 1.0 if higher_is_better else -1.0
    chosen = among[0]
    for arm in among[1:]:
        if sign * means_[arm] > sign * means_[chosen]:
            chosen = arm
    return chosen


@dataclass(frozen=True)
class Choice:
    """What ``choice.json`` holds: the declaration, every candidate's scores, the winner."""

    declared: dict[str, Any]  # ChoiceSpec.declared() when it was written
    scores: dict[str, dict[int, float]]  # arm -> training seed -> score (screening runs)
    chosen: str
    written: str  # ISO time
    definition: str  # the score in words
    teacher_mean_speed: float | None = None  # [m/s] the threshold's base, for success at speed

    @property
    def means(self) -> dict[str, float]:
        return means(self.scores)

    def to_json(self) -> str:
        data = dataclasses.asdict(self)
        data["scores"] = {
            arm: {str(seed): value for seed, value in per_seed.items()}
            for arm, per_seed in self.scores.items()
        }
        data["means"] = self.means
        return json.dumps(data, indent=2)

    @classmethod
    def from_json(cls, text: str) -> Choice:
        data = json.loads(text)
        data.pop("means", None)
        data["scores"] = {
            arm: {int(seed): float(value) for seed, value in per_seed.items()}
            for arm, per_seed in data["scores"].items()
        }
        return cls(**data)


def check_declared(choice: Choice, spec: ChoiceSpec, where: str) -> None:
    """Raise StudyError when the study file's ``[choice]`` is not the one ``choice`` was made
    under (``where``: its ``choice.json``)."""
    now = spec.declared()
    differ = sorted(
        k for k in set(now) | set(choice.declared) if now.get(k) != choice.declared.get(k)
    )
    if differ:
        was = {k: choice.declared.get(k) for k in differ}
        asks = {k: now.get(k) for k in differ}
        raise StudyError(
            f"{where} chose {choice.chosen} under another [choice] ({was}) than the study file "
            f"now declares ({asks}): a choice is made once; restore the declaration, or give "
            "another --out"
        )
