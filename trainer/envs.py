"""``make_env``: the highway and roundabout environments the trainers and the evaluation use.

The thesis varies four knobs: ``vehicles_density``, ``initial_spacing``, ``ego_spacing`` and the
initial lane. Each is a number (fixed) or a ``(low, high)`` range drawn uniformly at every reset
(the initial lane from ``low..high`` inclusive). highway-env has keys for three of them
(``vehicles_density``, ``ego_spacing``, ``initial_lane_id``); ``initial_spacing`` it has not, so the
factory does it: after highway-env has placed the traffic, the longitudinal distance of every
other vehicle from the ego is multiplied by it (1 = highway-env's own placement, 2 = twice as
far apart).

The agent learns from highway-env's 10 x 5 ``Kinematics`` (presence, x, y, vx, vy; highway-env's
normalization). The oracle is asked with the wire contract's own unnormalized observation,
built by :class:`trainer.observation.OracleObserver` from the same env.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np

from oracle_service.schemas import ENV_NAMES, EnvName

Range = tuple[float, float]

AGENT_FEATURES = ["presence", "x", "y", "vx", "vy"]
HIGHWAY_TARGET_SPEEDS = tuple(float(v) for v in np.linspace(5.0, 32.0, 9))  # [m/s]
ENV_IDS = {
    ("highway", True): "highway-fast-v0",
    ("highway", False): "highway-v0",
    ("roundabout", True): "roundabout-v0",
    ("roundabout", False): "roundabout-v0",
}


@dataclass
class EnvConfig:
    """One environment setting. Numbers are fixed; ``(low, high)`` pairs are drawn per episode."""

    env: EnvName = "highway"  # one of oracle_service.schemas.ENV_NAMES
    fast: bool = True  # highway-fast-v0 (5 Hz simulation, for training) or highway-v0 (15 Hz)
    vehicles_density: float | Range = 1.0  # highway-env's traffic density
    initial_spacing: float | Range = 1.0  # x the longitudinal gaps highway-env places
    ego_spacing: float | Range = 2.0  # highway-env's spacing of the ego's start
    initial_lane: int | tuple[int, int] | None = None  # None: highway-env draws it
    lanes_count: int = 4
    vehicles_count: int | None = None  # None: the env's default (50, fast: 20)
    duration: int | None = None  # [s] of an episode (= decisions); None: the env's default
    target_speeds: tuple[float, ...] | None = None  # [m/s]; None: 5..32 in 9 (highway)
    agent_vehicles: int = 10  # rows of the agent's Kinematics observation
    extra: dict[str, Any] = field(default_factory=dict)  # more highway-env config, verbatim

    def __post_init__(self) -> None:
        if self.env not in ENV_NAMES:
            raise ValueError(f"env must be one of {', '.join(ENV_NAMES)}, got {self.env!r}")
        for name in ("vehicles_density", "initial_spacing", "ego_spacing"):
            value = getattr(self, name)
            low, high = value if isinstance(value, tuple | list) else (value, value)
            if not 0 < low <= high:
                raise ValueError(f"{name} must be > 0 (or a range low <= high), got {value!r}")
        lane = self.initial_lane
        if lane is not None:
            low, high = lane if isinstance(lane, tuple | list) else (lane, lane)
            if not 0 <= low <= high < self.lanes_count:
                raise ValueError(
                    f"initial_lane {lane!r} is not a lane of a {self.lanes_count}-lane road"
                )
        if self.env == "roundabout":
            changed = [
                f.name
                for f in dataclasses.fields(self)
                if f.name in ("vehicles_density", "initial_spacing", "ego_spacing", "initial_lane")
                and getattr(self, f.name) != f.default
            ]
            if changed:
                raise ValueError(f"{', '.join(changed)} apply to the highway, not the roundabout")

    @property
    def env_id(self) -> str:
        return ENV_IDS[(self.env, self.fast)]

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvConfig:
        data = dict(data)
        for name in ("vehicles_density", "initial_spacing", "ego_spacing", "initial_lane"):
            if isinstance(data.get(name), list):
                data[name] = tuple(data[name])
        if isinstance(data.get("target_speeds"), list):
            data["target_speeds"] = tuple(data["target_speeds"])
        return cls(**data)

    def highway_env_config(self) -> dict[str, Any]:
        """The part of highway-env's config that does not change between episodes."""
        config: dict[str, Any] = {
            "observation": {
                "type": "Kinematics",
                "vehicles_count": self.agent_vehicles,
                "features": AGENT_FEATURES,
            },
        }
        speeds = self.target_speeds
        if speeds is None and self.env == "highway":
            speeds = HIGHWAY_TARGET_SPEEDS
        if speeds is not None:
            config["action"] = {"type": "DiscreteMetaAction", "target_speeds": list(speeds)}
        if self.env == "highway":
            config["lanes_count"] = self.lanes_count
        if self.vehicles_count is not None:
            config["vehicles_count"] = self.vehicles_count
        if self.duration is not None:
            config["duration"] = self.duration
        config.update(self.extra)
        return config


class ThesisKnobs(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Draws the thesis's knobs at every reset and applies ``initial_spacing``."""

    def __init__(self, env: gym.Env, config: EnvConfig) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, config=config)
        gym.Wrapper.__init__(self, env)
        self.config = config
        self._rng = np.random.default_rng()
        self.episode_knobs: dict[str, float | int | None] = {}

    def _draw(self, value: Any, integer: bool = False) -> Any:
        if not isinstance(value, tuple | list):
            return value
        low, high = value
        if integer:
            return int(self._rng.integers(low, high + 1))
        return float(self._rng.uniform(low, high))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        cfg = self.config
        knobs: dict[str, Any] = {}
        if cfg.env == "highway":
            knobs = {
                "vehicles_density": self._draw(cfg.vehicles_density),
                "ego_spacing": self._draw(cfg.ego_spacing),
                "initial_lane_id": self._draw(cfg.initial_lane, integer=True),
                "initial_spacing": self._draw(cfg.initial_spacing),
            }
            unwrapped: Any = self.env.unwrapped
            for key in ("vehicles_density", "ego_spacing", "initial_lane_id"):
                unwrapped.config[key] = knobs[key]
        self.episode_knobs = knobs
        obs, info = self.env.reset(seed=seed, options=options)
        spacing = knobs.get("initial_spacing", 1.0)
        if spacing != 1.0:
            highway: Any = self.env.unwrapped  # highway-env's AbstractEnv
            ego = highway.vehicle
            for vehicle in highway.road.vehicles:
                if vehicle is not ego:
                    dx = vehicle.position[0] - ego.position[0]
                    vehicle.position[0] = ego.position[0] + dx * spacing
            obs = highway.observation_type.observe()
        info = {**info, "knobs": dict(knobs)}
        return obs, info


def make_env(config: EnvConfig | None = None, render_mode: str | None = None) -> gym.Env:
    """A highway-env env for ``config`` (default: the highway training setting)."""
    config = config or EnvConfig()
    env_config = config.highway_env_config()
    if render_mode is not None:
        env_config["offscreen_rendering"] = True
    env = gym.make(config.env_id, config=env_config, render_mode=render_mode)
    return ThesisKnobs(env, config)
