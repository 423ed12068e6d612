"""Training run directories (``python -m trainer.train``) and the policies evaluated on them."""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from trainer.arms import ARMS, REFERENCE, policy_of
from trainer.config import TrainConfig
from trainer.envs import EnvConfig
from trainer.errors import RunError

log = logging.getLogger(__name__)

# The policies of ``--rl``, the reference and ``--rl-llm``, in the order tables show them.
POLICY_NAMES = ("rl", REFERENCE, "rl+llm")


@dataclass
class Run:
    """A training run directory written by ``python -m trainer.train``."""

    path: Path
    config: dict[str, Any]  # RUN/config.json
    env_config: EnvConfig  # config["env"]

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def shaping(self) -> str | None:
        return self.config.get("shaping")

    @property
    def policy(self) -> str:
        """The policy ``--runs`` groups it into (:func:`trainer.arms.policy_of`); RunError for
        a config.json that names none and has an unknown shaping."""
        try:
            return policy_of(self.config)
        except ValueError as exc:
            raise RunError(f"{self.path / 'config.json'}: {exc}") from exc

    @property
    def asked_oracle(self) -> bool:
        """Whether it trained against the oracle (its prompt variant is then the one asked)."""
        try:
            return TrainConfig.from_dict(self.config).asks_oracle
        except (TypeError, ValueError):  # a config.json of another version of TrainConfig
            return self.shaping in ("oracle", "match")

    @property
    def model_path(self) -> Path:
        return self.path / "model.zip"


def load_run(path: str | Path) -> Run:
    """Read ``RUN/config.json`` and check that ``RUN/model.zip`` exists."""
    path = Path(path)
    if not path.is_dir():
        raise RunError(f"run directory {path} does not exist")
    if not (path / "model.zip").is_file():
        raise RunError(f"run directory {path} has no model.zip (is the training finished?)")
    config_path = path / "config.json"
    if not config_path.is_file():
        raise RunError(f"run directory {path} has no config.json")
    try:
        config = json.loads(config_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise RunError(f"{config_path} is not valid JSON: {exc}") from exc
    if not isinstance(config, dict) or not isinstance(config.get("env"), dict):
        raise RunError(f"{config_path} has no 'env' object (an EnvConfig dict)")
    try:
        env_config = EnvConfig.from_dict(config["env"])
    except (TypeError, ValueError) as exc:
        raise RunError(f"{config_path}: 'env' is not a valid EnvConfig: {exc}") from exc
    return Run(path=path, config=config, env_config=env_config)


class Policy(Protocol):
    """Picks the actions of a batch of states; sees the oracle's recommendation for each."""

    name: str  # which model: a run directory's name, or "oracle"

    def act(
        self, observations: np.ndarray, recommendations: Sequence[Mapping[str, Any]]
    ) -> np.ndarray:
        """Actions (DiscreteMetaAction indices) for ``observations`` (stacked agent obs)."""
        ...


class DQNPolicy:
    """A trained ``stable_baselines3.DQN``, acting greedily."""

    def __init__(self, model: Any, name: str = "dqn") -> None:
        self.model = model
        self.name = name

    @classmethod
    def load(cls, run: Run | str | Path) -> DQNPolicy:
        from stable_baselines3 import DQN

        run = run if isinstance(run, Run) else load_run(run)
        return cls(DQN.load(run.model_path, device="cpu"), name=run.name)

    def check_spaces(self, observation_space: Any, action_space: Any) -> None:
        """Raise if the model was trained on other observation or action spaces."""
        expected, got = self.model.observation_space.shape, observation_space.shape
        if expected != got:
            raise RunError(
                f"model {self.name} expects observations of shape {expected}, the evaluation "
                f"env gives {got}; evaluate on the env config it was trained with"
            )
        if getattr(self.model.action_space, "n", None) != getattr(action_space, "n", None):
            raise RunError(
                f"model {self.name} has {self.model.action_space} actions, the evaluation env "
                f"{action_space}"
            )

    def act(
        self, observations: np.ndarray, recommendations: Sequence[Mapping[str, Any]]
    ) -> np.ndarray:
        actions, _ = self.model.predict(observations, deterministic=True)
        return np.asarray(actions).reshape(-1)


class OraclePolicy:
    """The oracle as the driver: takes the recommended action."""

    name = "oracle"

    def act(
        self, observations: np.ndarray, recommendations: Sequence[Mapping[str, Any]]
    ) -> np.ndarray:
        return np.array([int(r["action"]) for r in recommendations], dtype=np.int64)


def check_shaping(run: Run, policy: str) -> None:
    """Raise :class:`RunError` if ``run`` was trained with another shaping than arm ``policy``'s
    (``--rl``: ``none``, ``--rl-llm``: ``oracle``)."""
    needed = ARMS[policy].shaping
    if run.shaping is not None and run.shaping != needed:
        raise RunError(
            f"run {run.path} was trained with shaping {run.shaping!r}; policy {policy} needs "
            f"shaping {needed!r}"
        )


def group_runs(
    rl: Sequence[Path], rl_llm: Sequence[Path], runs: Sequence[Path]
) -> dict[str, list[Run]]:
    """policy -> its runs: ``rl`` (``--rl``: shaping none), ``rl_llm`` (``--rl-llm``: shaping
    oracle), and each of ``runs`` (``--runs``) in its own (:attr:`Run.policy`); raises
    RunError."""
    groups: dict[str, list[Run]] = {}
    for policy, paths in (("rl", rl), ("rl+llm", rl_llm)):
        for path in paths:
            run = load_run(path)
            check_shaping(run, policy)
            groups.setdefault(policy, []).append(run)
    for path in runs:
        run = load_run(path)
        groups.setdefault(run.policy, []).append(run)
    return groups


def training_prompt(runs: Sequence[Run]) -> str:
    """The prompt variant the runs that trained against the oracle were trained with (``full``
    when none did or says)."""
    prompts = {run.config.get("prompt") or "full" for run in runs if run.asked_oracle} or {"full"}
    if len(prompts) > 1:
        log.warning("the runs were trained with prompts %s; asking with 'full'", prompts)
        return "full"
    return prompts.pop()
