"""``make_env``: the highway and roundabout environments the trainers and the evaluation use.

The thesis varies four knobs: ``vehicles_density``, ``initial_spacing``, ``ego_spacing`` and the
initial lane. Each is a number (fixed) or a ``(low, high)`` range drawn uniformly at every reset
(the initial lane from ``low..high`` inclusive). highway-env has keys for three of them
(``vehicles_density``, ``ego_spacing``, ``initial_lane_id``); ``initial_spacing`` it has not, so the
factory does it: after highway-env has placed the traffic, the longitudinal distance of every
other vehicle from the ego is multiplied by it (1 = highway-env's own placement, 2 = twice as
far apart).

The agent learns from highway-env's 10 x 5 ``Kinematics`` (presence, x, y, vx, vy; highway-env's
normalization), built after each reset by :class:`trainer.kinematics.NumpyKinematics`: the same
arrays without highway-env's pandas round trip (``make_env(..., numpy_observation=False)`` keeps
highway-env's own, which the tests compare it with). The oracle is asked with the wire
contract's own unnormalized observation, built by :class:`trainer.observation.OracleObserver`
from the same env.

Named settings, defined once here and used by ``trainer.evaluate --preset``, the study and the
driving benchmarks (:data:`PRESETS`, :func:`preset`):

* ``train``: the training setting, ``EnvConfig()`` (``highway-fast-v0``, 4 lanes, density 1);
* ``dilu``: the setting of the published LLM drivers (DiLu, Wen et al., ICLR 2024):
  ``highway-v0``, 4 lanes, density 2, 30 s episodes, ego spacing 4, target speeds 5..32 m/s in
  9. Every other field keeps its default, so a DQN trained on the default highway setting sees
  the same observation (10 x 5) and action (5 meta-actions) spaces in it.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from common.cli import option
from oracle_service.contract.schemas import ENV_NAMES, EnvName

Range = tuple[float, float]

AGENT_FEATURES = ["presence", "x", "y", "vx", "vy"]
HIGHWAY_TARGET_SPEEDS = tuple(float(v) for v in np.linspace(5.0, 32.0, 9))  # [m/s]
ENV_IDS = {
    ("highway", True): "highway-fast-v0",
    ("highway", False): "highway-v0",
    ("roundabout", True): "roundabout-v0",
    ("roundabout", False): "roundabout-v0",
}


def number_or_range(text: str) -> float | Range:
    """``"1.5"`` -> 1.5, ``"1:2"`` -> (1.0, 2.0)."""
    if ":" in text:
        low, high = text.split(":", 1)
        return (float(low), float(high))
    return float(text)


def lane_or_range(text: str) -> int | tuple[int, int] | None:
    """``"2"`` -> 2, ``"0:2"`` -> (0, 2), ``"random"`` -> None."""
    if text == "random":
        return None
    if ":" in text:
        low, high = text.split(":", 1)
        return (int(low), int(high))
    return int(text)


def show_range(value: Any) -> str:
    """The command-line spelling of a knob: ``N``, ``LOW:HIGH`` or ``random``."""
    if value is None:
        return "random"
    if isinstance(value, tuple | list):
        return ":".join(f"{v:g}" for v in value)
    return f"{value:g}"


@dataclass
class EnvConfig:
    """One environment setting. Numbers are fixed; ``(low, high)`` pairs are drawn per episode."""

    env: EnvName = "highway"  # the road
    fast: bool = field(
        default=True,
        metadata=option(
            "highway-v0 (15 Hz simulation) instead of highway-fast-v0 (5 Hz, for training)",
            flag="--slow",
            invert=True,
        ),
    )
    vehicles_density: float | Range = field(
        default=1.0,
        metadata=option(
            "highway-env's traffic density: N, or LOW:HIGH drawn per episode",
            flag="--density",
            parse=number_or_range,
            show=show_range,
        ),
    )
    initial_spacing: float | Range = field(
        default=1.0,
        metadata=option(
            "x the longitudinal gaps highway-env places: N or LOW:HIGH",
            parse=number_or_range,
            show=show_range,
        ),
    )
    ego_spacing: float | Range = field(
        default=2.0,
        metadata=option(
            "highway-env's spacing of the ego's start: N or LOW:HIGH",
            parse=number_or_range,
            show=show_range,
        ),
    )
    initial_lane: int | tuple[int, int] | None = field(
        default=None,
        metadata=option(
            "the ego's first lane: N, LOW:HIGH, or random (highway-env draws it)",
            parse=lane_or_range,
            show=show_range,
        ),
    )
    lanes_count: int = field(default=4, metadata=option("lanes of the highway", flag="--lanes"))
    vehicles_count: int | None = None  # other vehicles; unset: the env's default (50, fast: 20)
    duration: int | None = None  # [s] of an episode (= decisions); unset: the env's default
    target_speeds: tuple[float, ...] | None = None  # [m/s] meta-action speeds; unset: 5..32 in 9
    agent_vehicles: int = 10  # rows of the agent's Kinematics observation
    extra: dict[str, Any] = field(  # more highway-env config, verbatim
        default_factory=dict, metadata=option(cli=False)
    )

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


PRESETS: dict[str, EnvConfig] = {
    "train": EnvConfig(),
    "dilu": EnvConfig(
        fast=False,  # highway-v0
        lanes_count=4,
        vehicles_density=2.0,
        duration=30,  # [s]
        ego_spacing=4.0,
        target_speeds=HIGHWAY_TARGET_SPEEDS,
    ),
}


def preset(name: str) -> EnvConfig:
    """A copy of the named :data:`PRESETS` setting (a copy: callers may change it)."""
    if name not in PRESETS:
        raise ValueError(f"unknown env preset {name!r}; known presets: {', '.join(PRESETS)}")
    return copy.deepcopy(PRESETS[name])


class ThesisKnobs(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Draws the thesis's knobs at every reset and applies ``initial_spacing``."""

    def __init__(self, env: gym.Env, config: EnvConfig, numpy_observation: bool = True) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, config=config, numpy_observation=numpy_observation
        )
        gym.Wrapper.__init__(self, env)
        self.config = config
        self.numpy_observation = numpy_observation
        self._rng = np.random.default_rng()
        self.episode_knobs: dict[str, float | int | None] = {}

    def _draw(self, value: Any, integer: bool = False) -> Any:
        if not isinstance(value, tuple | list):
            return value
        low, high = value
        if integer:
            return int(self._rng.integers(low, high + 1))
        return float(self._rng.uniform(low, high))

    def rng_state(self) -> dict[str, Any]:
        """The random streams of the episodes to come: highway-env's generator (traffic) and
        the knobs' (checkpoints save it, so a resumed run continues it, not replays it)."""
        base: Any = self.env.unwrapped
        return {
            "env": base.np_random.bit_generator.state,
            "knobs": self._rng.bit_generator.state,
        }

    def set_rng_state(self, state: dict[str, Any]) -> None:
        """Continue the streams of :meth:`rng_state` (the next unseeded reset draws from them)."""
        base: Any = self.env.unwrapped
        generator = np.random.Generator(np.random.PCG64())
        generator.bit_generator.state = state["env"]
        base.np_random = generator
        self._rng = np.random.Generator(np.random.PCG64())
        self._rng.bit_generator.state = state["knobs"]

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
        if self.numpy_observation:  # reset built highway-env's observation type anew
            from trainer.kinematics import numpy_kinematics

            numpy_kinematics(self.env)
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


def headless_video_driver() -> None:
    """On a machine with no display, SDL's ``offscreen`` video driver for highway-env's viewer:
    left to choose, SDL tries Wayland first and prints ``error: XDG_RUNTIME_DIR is invalid or
    not set`` on every headless run. Not ``dummy``: with that one the viewer draws nothing. A
    driver the user chose is kept."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")


def make_env(
    config: EnvConfig | None = None,
    render_mode: str | None = None,
    numpy_observation: bool = True,
) -> gym.Env:
    """A highway-env env for ``config`` (default: the highway training setting).
    ``numpy_observation=False``: highway-env's own Kinematics code builds the agent's
    observation at every step (the same arrays, through pandas; for comparisons)."""
    # highway-env (it registers the envs) is imported by the first env made, not with this
    # module: EnvConfig, the presets and the wrapper are all that the study, its drivers and
    # the sweep need of it, and its import (pandas, matplotlib, pygame) costs each of those
    # processes more than a second of CPU.
    import highway_env  # noqa: F401

    config = config or EnvConfig()
    env_config = config.highway_env_config()
    if render_mode is not None:
        env_config["offscreen_rendering"] = True
        headless_video_driver()
    env = gym.make(config.env_id, config=env_config, render_mode=render_mode)
    return ThesisKnobs(env, config, numpy_observation=numpy_observation)
