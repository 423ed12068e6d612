"""Simulating the dataset's episodes: the settings that determine them, and one chunk's rows.

Every episode draws the thesis's four knobs (vehicles density, initial spacing, initial lane,
ego spacing) at random; the ego moves by ``--policy``: ``mixed`` (default) follows the heuristic
driver but takes a random action with probability ``--epsilon``, so that the data holds both the
states a careful driver reaches and the odd ones a learning agent visits. A chunk's rows are a
pure function of the settings and the chunk number, which is what makes a rerun resume.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import typing
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from common.cli import option
from oracle_service.contract.schemas import Action, Observation
from oracle_service.domain.heuristic import decide
from oracle_service.domain.scene import analyse
from trainer.envs import EnvConfig, make_env
from trainer.observation import OracleObserver

Policy = Literal["mixed", "heuristic", "random"]
POLICIES: tuple[str, ...] = typing.get_args(Policy)


def low_high(kind: type) -> Callable[[str], tuple[Any, Any]]:
    """The parser of a ``LOW,HIGH`` range (``"1.5"`` is ``(1.5, 1.5)``)."""

    def parse(text: str) -> tuple[Any, Any]:
        values = [kind(v) for v in text.replace(",", " ").split()]
        if len(values) == 1:
            values *= 2
        if len(values) != 2:
            raise argparse.ArgumentTypeError(f"expected LOW,HIGH or one value, got {text!r}")
        return values[0], values[1]

    return parse


def _show_range(value: tuple[Any, Any]) -> str:
    return f"{value[0]},{value[1]}"


def _range(help: str, kind: type, flag: str | None = None) -> dict[str, Any]:
    return option(help, flag=flag, parse=low_high(kind), show=_show_range, metavar="LOW,HIGH")


def _backend(text: str) -> str | None:
    return None if text == "chain" else text


@dataclass(frozen=True)
class DatasetConfig:
    """What determines the data: a rerun continues only with the same values.

    The fields are the options of ``python -m surrogate.dataset`` (:mod:`common.cli`).
    """

    samples: int = 20_000  # labeled observations to collect
    seed: int = 0  # of the episodes and of the mixed policy's random actions
    backend: str | None = field(
        default="heuristic",
        metadata=option(
            "link to label with: heuristic, claude, openai, surrogate, or 'chain' for the "
            "oracle's current answer chain",
            parse=_backend,
            show=lambda value: value or "chain",
        ),
    )  # None: the oracle's current chain
    policy: Policy = "mixed"  # how the ego drives (mixed: the heuristic, random w.p. --epsilon)
    epsilon: float = 0.3  # probability of a random action under the mixed policy
    vehicles_density: tuple[float, float] = field(
        default=(0.5, 2.5), metadata=_range("traffic density drawn per episode", float, "--density")
    )
    initial_spacing: tuple[float, float] = field(
        default=(0.5, 2.0), metadata=_range("initial spacing drawn per episode", float)
    )
    ego_spacing: tuple[float, float] = field(
        default=(1.0, 3.0), metadata=_range("the ego's spacing drawn per episode", float)
    )
    initial_lane: tuple[int, int] = field(
        default=(0, 3), metadata=_range("the ego's first lane drawn per episode", int)
    )
    lanes_count: int = field(default=4, metadata=option("lanes of the highway", flag="--lanes"))
    duration: int = 40  # [s] per episode (one decision per second)
    chunk_episodes: int = 25  # episodes per chunk: the unit that a rerun resumes from

    def __post_init__(self) -> None:
        if self.samples < 1:
            raise ValueError(f"--samples must be >= 1, got {self.samples}")
        if self.policy not in POLICIES:
            raise ValueError(f"--policy must be one of {POLICIES}, got {self.policy!r}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"--epsilon must be in [0, 1], got {self.epsilon}")
        if self.chunk_episodes < 1:
            raise ValueError(f"--chunk-episodes must be >= 1, got {self.chunk_episodes}")
        # EnvConfig validates the knob ranges and the lanes.
        self.env_config()

    def env_config(self) -> EnvConfig:
        return EnvConfig(
            env="highway",
            fast=True,
            vehicles_density=self.vehicles_density,
            initial_spacing=self.initial_spacing,
            ego_spacing=self.ego_spacing,
            initial_lane=self.initial_lane,
            lanes_count=self.lanes_count,
            duration=self.duration,
        )

    def fingerprint(self) -> str:
        """Of everything but ``samples`` (asking for more continues the same sequence)."""
        data = {k: v for k, v in asdict(self).items() if k != "samples"}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def simulate_chunk(config: DatasetConfig, chunk: int) -> list[dict[str, Any]]:
    """The rows (without labels) of the episodes of ``chunk``; a pure function of its inputs."""
    env = make_env(config.env_config())
    observer = OracleObserver(env)
    rows: list[dict[str, Any]] = []
    try:
        for episode in range(chunk * config.chunk_episodes, (chunk + 1) * config.chunk_episodes):
            env_seed = config.seed * 1_000_003 + episode
            rng = np.random.default_rng(env_seed)
            _, info = env.reset(seed=env_seed)
            _skip_agent_observation(env)  # after the reset, which makes a new observation type
            knobs = info["knobs"]
            last: int | None = None
            for step in range(config.duration):
                body = observer.observe(last)
                action = _policy_action(config, body, rng)
                rows.append(
                    {
                        "episode": episode,
                        "step": step,
                        "env_seed": env_seed,
                        "vehicles_density": float(knobs["vehicles_density"]),
                        "initial_spacing": float(knobs["initial_spacing"]),
                        "ego_spacing": float(knobs["ego_spacing"]),
                        "initial_lane": int(knobs["initial_lane_id"]),
                        "observation": json.dumps(body, separators=(",", ":")),
                        "policy_action": action,
                    }
                )
                _, _, terminated, truncated, _ = env.step(action)
                last = action
                if terminated or truncated:
                    break
    finally:
        env.close()
    return rows


def _skip_agent_observation(env: Any) -> None:
    """Nothing here reads the agent's normalized observation, which highway-env builds through
    pandas at every step (a third of the simulation time): return zeros of its shape instead.
    Until the next ``reset``: highway-env's ``reset`` builds its observation type anew.

    A new array each time: gymnasium's environment checker warns when two steps return the same
    object (a ``UserWarning`` a user of ``surrogate.dataset`` sees), and a small new array costs
    nothing beside the step."""
    observation_type = env.unwrapped.observation_type
    shape = observation_type.space().shape
    observation_type.observe = lambda: np.zeros(shape, dtype=np.float32)


def _policy_action(config: DatasetConfig, body: dict[str, Any], rng: np.random.Generator) -> int:
    explore = config.policy == "random" or (
        config.policy == "mixed" and rng.random() < config.epsilon
    )
    if explore:
        return int(rng.integers(len(Action)))
    return int(decide(analyse(Observation.model_validate(body))).action)


def simulate_in_worker(config: DatasetConfig, chunk: int) -> list[dict[str, Any]]:
    """:func:`simulate_chunk` in a pool process, on one torch thread."""
    import torch

    torch.set_num_threads(1)
    return simulate_chunk(config, chunk)
