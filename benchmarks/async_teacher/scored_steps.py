"""bench-calls's recorded steps as :mod:`benchmarks.async_teacher.what_if` replays them: per
step the request, its prompt's digest, the teacher's and the heuristic's answers and the scene
features, scored once and kept in an ``.npz``."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class Steps:
    """The recorded run, as the simulation needs it: per step, the observation (JSON), its
    prompt (the key the cache and the queue use), the teacher's and the heuristic's answers and
    the scene features."""

    observations: list[str]
    keys: list[str]
    truth: np.ndarray
    heuristic: np.ndarray
    X: np.ndarray


def prompt_key(text: str) -> str:
    """The prompt the oracle writes for a request (JSON text): what the cache and the queue key
    on (the oracle's ``prompt_id`` hashes it with the model and the variant, both fixed here)."""
    from oracle_service.contract.schemas import Observation
    from oracle_service.domain.prompts import build_prompt
    from oracle_service.domain.scene import analyse

    observation = Observation.model_validate_json(text)
    return _digest(build_prompt(analyse(observation), observation.prompt).user)


def _digest(prompt: str) -> str:
    return hashlib.sha256(prompt.encode()).hexdigest()[:24]


def load_steps(observations: Sequence[str], profile: str, cache: Path | None = None) -> Steps:
    """The recorded steps scored (kept in ``cache``, an ``.npz``, for the next start: scoring
    100,000 prompts takes minutes; used only for the same observations and teacher)."""
    digest = hashlib.sha256("\n".join([profile, *observations]).encode()).hexdigest()
    if cache is not None and cache.is_file():
        held = np.load(cache)
        if "digest" in held.files and str(held["digest"]) == digest:
            return Steps(list(observations), held["keys"].tolist(), held["truth"],
                         held["heuristic"], held["X"])  # fmt: skip
    from benchmarks.async_teacher.score import prompt_teacher
    from oracle_service.contract.schemas import Observation
    from oracle_service.domain.heuristic import decide
    from oracle_service.domain.prompts import build_prompt
    from oracle_service.domain.scene import analyse
    from surrogate.features import batch_of
    from surrogate.features import features as feature_matrix

    teacher = prompt_teacher(profile)
    memo: dict[str, int] = {}
    keys, truth, heuristic = [], [], []
    for text in observations:
        observation = Observation.model_validate_json(text)
        scene = analyse(observation)
        user = build_prompt(scene, observation.prompt).user
        if user not in memo:
            memo[user] = teacher(user)
        keys.append(_digest(user))
        truth.append(memo[user])
        heuristic.append(int(decide(scene).action))
    X = feature_matrix(batch_of(list(observations)), "scene")
    steps = Steps(list(observations), keys, np.array(truth), np.array(heuristic), X)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, keys=np.array(keys), truth=steps.truth, heuristic=steps.heuristic, X=X,
                 digest=np.array(digest))  # fmt: skip
    return steps


def features_of(observations: Sequence[str]) -> np.ndarray:
    from surrogate.features import batch_of
    from surrogate.features import features as feature_matrix

    return feature_matrix(batch_of(list(observations)), "scene")
