"""The ``rl+async`` arm's settings (a study file's ``[async]`` table) and its budget pace.

An ``rl+async`` run is shaped by an LLM teacher that its oracle asks in the background
(``ORACLE_CHAIN_MODE=async``): a step is answered at once by a stand-in (the surrogate's guess,
or the heuristic's) while the teacher labels the queued observations under a call budget, and a
distiller refits the surrogate from those labels. Each run has its own oracle, cache, budget,
bootstrap and distiller; :mod:`trainer.study.async_run` drives one.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trainer.study.errors import StudyError

DISTILL_MODELS = ("rf", "xgb", "voting", "mlp", "svc")  # surrogate.distill --model (tested)
TEACHER_CALLS = "teacher_calls.json"  # in the run directory, written last: the run's ledger
ASYNC_JSON = "async.json"  # in the run directory: the driver's AsyncRun


@dataclass(frozen=True)
class AsyncSpec:
    """The ``rl+async`` arm: every run has its own oracle (chain
    ``cache,surrogate,<teacher>,heuristic`` in async mode), budget, bootstrap and distiller."""

    latency_s: float = 1.5  # [s] the fake teacher's latency for these runs (fake teachers only)
    bootstrap: int = 300  # teacher labels (POST /label) each run starts from; part of `calls`
    calls: int = 1000  # teacher calls per run in all, the bootstrap's included (the budget)
    tranche_every: int = 1000  # [steps] the call budget grows by an equal share this often
    distill_every: int = 100  # [labels] the distiller refits once this many new labels are in
    # (or a fifth of that many whenever the budget is spent: surrogate.distill's default)
    min_confidence: float = 1.0  # the surrogate answers at or above; below: queued for the LLM
    model: str = "xgb"  # the distiller's surrogate.fit --model

    def __post_init__(self) -> None:
        def bad(key: str, value: Any, expected: str) -> StudyError:
            return StudyError(f"[async] {key} must be {expected}, got {value!r}")

        for key in ("bootstrap", "calls", "tranche_every", "distill_every"):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise bad(key, value, "a positive integer")
        if self.distill_every < 2:
            raise bad("distill_every", self.distill_every, "at least 2 (a round holds some out)")
        if self.bootstrap >= self.calls:
            raise bad("bootstrap", self.bootstrap, f"below calls ({self.calls})")
        latency = self.latency_s
        if not isinstance(latency, int | float) or not 0 <= latency < 600:
            raise bad("latency_s", latency, "a number of seconds in [0, 600)")
        mc = self.min_confidence
        if not isinstance(mc, int | float) or isinstance(mc, bool) or not 0 <= mc <= 1:
            raise bad("min_confidence", mc, "a number in [0, 1]")
        if self.model not in DISTILL_MODELS:
            raise bad("model", self.model, f"one of {list(DISTILL_MODELS)}")

    def tranche_limit(self, step: int, start_calls: int, timesteps: int, pace: float = 1.0) -> int:
        """:func:`tranche_limit` of this arm's ``calls`` and ``tranche_every``."""
        return tranche_limit(step, start_calls, self.calls, timesteps, self.tranche_every, pace)


def tranche_limit(
    step: int, start_calls: int, calls: int, timesteps: int, every: int, pace: float = 1.0
) -> int:
    """The call budget while the trainer is at ``step`` of a run of ``timesteps``:
    ``start_calls`` (the bootstrap's) plus an equal share of the rest per ``every`` steps
    begun, the shares spread over the first ``pace`` of the run (1.0: all of it; a run shorter
    than one tranche gets every call at once), at most ``calls``.

    The one formula of the budget's pace: the study's runs (:class:`AsyncSpec`), the benchmark
    of the asynchronous teacher (its ``--pace``) and its offline simulation
    (``benchmarks.async_teacher.what_if``) all raise the budget by it."""
    if not 0.0 < pace <= 1.0:
        raise ValueError(f"pace must be in (0, 1], got {pace}")
    if every < 1:
        raise ValueError(f"a tranche must be at least 1 step, got {every}")
    tranches = max(round(pace * timesteps) // every, 1)
    share = (calls - start_calls) / tranches
    return min(round(start_calls + share * (step // every + 1)), calls)


@dataclass(frozen=True)
class AsyncRun:
    """What the driver needs beside the run's TrainConfig (``async.json``, written by the study)."""

    spec: AsyncSpec
    work: Path  # the run's oracle cache, bootstrap and distiller go here
    link: str  # the oracle link of the teacher: claude or openai
    teacher: str  # the study's name for it (fake:assertive, claude, ...)
    seed: int  # of the bootstrap's episodes and the distiller's fits
    teacher_env: dict[str, str] = field(default_factory=dict)  # settings that reach the teacher

    @property
    def cache(self) -> Path:
        return self.work / "cache"

    @property
    def boot(self) -> Path:
        return self.work / "bootstrap"

    @property
    def distiller(self) -> Path:
        return self.work / "distiller"

    def to_json(self) -> str:
        data = dataclasses.asdict(self)
        data["work"] = str(self.work)
        return json.dumps(data, indent=2)

    @classmethod
    def from_json(cls, text: str) -> AsyncRun:
        data = json.loads(text)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        missing = sorted(known - set(data) - {"teacher_env"})
        if unknown or missing:
            raise StudyError(f"async.json: unknown key(s) {unknown}, missing key(s) {missing}")
        if data["link"] not in ("claude", "openai"):
            raise StudyError(f"async.json: link must be claude or openai, got {data['link']!r}")
        spec = data.pop("spec")
        if not isinstance(spec, dict):
            raise StudyError(f"async.json: spec must be an object, got {spec!r}")
        fields = {f.name for f in dataclasses.fields(AsyncSpec)}
        if set(spec) - fields:
            raise StudyError(f"async.json spec: unknown key(s) {sorted(set(spec) - fields)}")
        return cls(spec=AsyncSpec(**spec), **{**data, "work": Path(data["work"])})
