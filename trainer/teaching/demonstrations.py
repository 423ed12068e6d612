"""Demonstrations (DQfD, Hester et al., AAAI 2018): episodes driven by the oracle, recorded
with their rewards before the agent trains.

Each step asks the oracle once (``POST /recommend``; its answer is the action taken), so it is
counted and paid like any other teacher call: the oracle's budget and ledger see it. Episode
``k`` of run seed ``s`` is ``reset(seed=DEMO_SEED0 + s * DEMO_STRIDE + k)``, apart from the
training episodes (seeded ``s``, then the env's own stream) and from the evaluation's
held-out seeds (1,000,000 and up to 2,100,000). The reward stored is the run's own reward term
applied to the teacher's action (:mod:`trainer.teaching.rewards`), so demonstrations and the
agent's transitions are on one scale.

The recording is saved to ``RUN/demonstrations.npz`` after every episode (atomically), so a
run killed while it records continues from the episodes it has, and a resumed run never asks
for them again.
"""

from __future__ import annotations

import io
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.files import write_atomically
from oracle_service.contract.schemas import ACTION_NAMES
from trainer.envs import EnvConfig, make_env
from trainer.observation import OracleObserver
from trainer.teaching.rewards import RewardTerm

log = logging.getLogger(__name__)

DEMO_SEED0 = 50_000_000  # episode seeds of demonstrations: DEMO_SEED0 + seed * DEMO_STRIDE + k
DEMO_STRIDE = 100_000
FILE = "demonstrations.npz"


@dataclass
class Demonstrations:
    """Transitions driven by the oracle: ``dones`` is 1 where a step terminated its episode."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    dones: np.ndarray
    episodes: int  # whole episodes recorded (the next one to record is this index)

    def __len__(self) -> int:
        return len(self.actions)

    def save(self, path: Path) -> None:
        buffer = io.BytesIO()
        np.savez(
            buffer,
            observations=self.observations,
            actions=self.actions,
            rewards=self.rewards,
            next_observations=self.next_observations,
            dones=self.dones,
            episodes=np.array(self.episodes),
        )
        write_atomically(path, buffer.getvalue())

    @classmethod
    def load(cls, path: Path) -> Demonstrations:
        with np.load(path) as data:
            return cls(
                observations=data["observations"],
                actions=data["actions"],
                rewards=data["rewards"],
                next_observations=data["next_observations"],
                dones=data["dones"],
                episodes=int(data["episodes"]),
            )


def record(
    env_config: EnvConfig,
    client: Any,
    steps: int,
    seed: int,
    term: RewardTerm,
    path: Path,
    prompt: str = "full",
) -> Demonstrations:
    """At least ``steps`` oracle-driven steps (whole episodes; the last one is cut at
    ``steps``), continuing the recording at ``path`` if there is one; saved there as it goes.
    ``client``: anything with ``recommend(body)`` (an :class:`trainer.client.OracleClient`)."""
    columns: dict[str, list[Any]] = {k: [] for k in ("obs", "act", "rew", "next", "done")}
    episodes = 0
    if path.is_file():
        done = Demonstrations.load(path)
        if len(done) >= steps:
            return done
        episodes = done.episodes
        columns = {
            "obs": list(done.observations), "act": list(done.actions), "rew": list(done.rewards),
            "next": list(done.next_observations), "done": list(done.dones),
        }  # fmt: skip
        log.info("demonstrations: %d steps of %d recorded; continuing", len(done), steps)
    env = make_env(env_config)
    try:
        while len(columns["act"]) < steps:
            obs, _ = env.reset(seed=DEMO_SEED0 + seed * DEMO_STRIDE + episodes)
            observer = OracleObserver(env)
            last: str | None = None
            ended = False
            while not ended and len(columns["act"]) < steps:
                body = observer.observe(last)
                body["prompt"] = prompt
                action = int(client.recommend(body)["action"])
                next_obs, reward, terminated, truncated, _ = env.step(action)
                ended = bool(terminated or truncated)
                rec = {"action": action}
                shaped, _ = term(0, float(reward), action, rec, bool(terminated), ended)
                for key, value in (("obs", obs), ("act", action), ("rew", shaped),
                                   ("next", next_obs), ("done", float(terminated))):  # fmt: skip
                    columns[key].append(value)
                obs, last = next_obs, ACTION_NAMES[action]
            episodes += 1
            demos = _stack(columns, episodes)
            demos.save(path)
            log.info("demonstrations: %d/%d steps (%d episodes)", len(demos), steps, episodes)
    finally:
        env.close()
    return _stack(columns, episodes)


def _stack(columns: dict[str, list[Any]], episodes: int) -> Demonstrations:
    return Demonstrations(
        observations=np.asarray(columns["obs"], dtype=np.float32),
        actions=np.asarray(columns["act"], dtype=np.int64),
        rewards=np.asarray(columns["rew"], dtype=np.float32),
        next_observations=np.asarray(columns["next"], dtype=np.float32),
        dones=np.asarray(columns["done"], dtype=np.float32),
        episodes=episodes,
    )
