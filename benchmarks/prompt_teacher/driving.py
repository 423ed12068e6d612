"""Driving seeded highway-env episodes with a driver that sees an oracle request body.

A driver is ``body -> action name``: the heuristic on the observation, the prompt teacher on the
prompt built in-process, or whatever the oracle answers over HTTP (chain ``claude`` on the fake
Claude serving the teacher). Episode seed ``s`` is ``env.reset(seed=s)`` of the setting: a
``trainer.envs`` preset (``dilu``, ``train``) or ``roundabout`` (highway-env's roundabout-v0), so
every driver meets the same traffic at the start. Every state a driver visits goes to
``visit(body, taken action)``, so that what other drivers would have done there can be tallied.

Figures, as ``benchmarks.heuristic_driver`` counts them: success (no collision of the ego during
the whole episode), mean speed (the ego's speed after every decision, over all steps of all
episodes), lane changes per minute (the ego's lane index changing between two decisions on the
same road segment; one decision per second).

An episode is a record (:class:`Episode`, a JSON line): a long measurement is written episode by
episode and picked up where it stopped (:func:`summarize` aggregates the records).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from oracle_service.contract.schemas import Action
from trainer.envs import EnvConfig, make_env, preset
from trainer.observation import OracleObserver

Body = dict[str, Any]
Driver = Callable[[Body], str]
Visit = Callable[[Body, str], None]
SETTINGS = ("dilu", "train", "roundabout")


@dataclass
class Episode:
    setting: str
    driver: str
    seed: int
    crashed: bool
    steps: int  # decisions
    speed_sum: float  # [m/s] sum of the ego's speed after every decision
    lane_changes: int
    visited: dict[str, Any] = field(default_factory=dict)  # tallies on the visited states
    sources: dict[str, int] = field(default_factory=dict)  # oracle answers by source


def env_config(setting: str) -> EnvConfig:
    """The env of a setting name; ``ValueError`` names an unknown one."""
    if setting == "roundabout":
        return EnvConfig(env="roundabout")
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; expected one of {', '.join(SETTINGS)}")
    return preset(setting)


class Road:
    """One env of a setting and its oracle observer, reused across episodes."""

    def __init__(self, setting: str) -> None:
        self.setting = setting
        self.env = make_env(env_config(setting))
        self.observer = OracleObserver(self.env)

    def close(self) -> None:
        self.env.close()

    def episode(self, name: str, driver: Driver, seed: int, visit: Visit) -> Episode:
        """One episode of ``driver`` from ``reset(seed=seed)`` to its end or its crash."""
        env = self.env
        env.reset(seed=seed)
        ego = env.unwrapped.vehicle
        last: str | None = None
        steps, speed_sum, changes = 0, 0.0, 0
        done = False
        while not done:
            body = self.observer.observe(last)
            action = driver(body)
            visit(body, action)
            before = ego.lane_index
            _, _, terminated, truncated, _ = env.step(int(Action[action]))
            ego = env.unwrapped.vehicle
            after = ego.lane_index
            if before[:2] == after[:2] and before[2] != after[2]:
                changes += 1
            steps += 1
            speed_sum += float(ego.speed)
            last = action
            done = terminated or truncated
        return Episode(self.setting, name, seed, bool(ego.crashed), steps, speed_sum, changes)


def summarize(episodes: Iterable[Episode]) -> dict[str, Any]:
    """Success and collision rate, mean speed [m/s], lane changes per minute, of ``episodes``."""
    done = list(episodes)
    if not done:
        raise ValueError("no episodes to summarize")
    steps = sum(e.steps for e in done)
    crashed = sorted(e.seed for e in done if e.crashed)
    return {
        "episodes": len(done),
        "seeds": sorted(e.seed for e in done),
        "success_rate": 1.0 - len(crashed) / len(done),
        "collision_rate": len(crashed) / len(done),
        "mean_speed": sum(e.speed_sum for e in done) / max(steps, 1),
        "lane_changes_per_min": sum(e.lane_changes for e in done) / max(steps / 60.0, 1e-9),
        "steps": steps,
        "crashed_seeds": crashed,
    }
