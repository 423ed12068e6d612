"""make_env: the thesis's knobs, fixed or drawn per episode, and the agent's observation."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("highway_env")

from tests.conftest import ROOT
from trainer.envs import HIGHWAY_TARGET_SPEEDS, PRESETS, EnvConfig, make_env, preset


def test_defaults_are_the_training_setting():
    env = make_env()
    obs, info = env.reset(seed=0)
    assert env.unwrapped.spec.id == "highway-fast-v0"
    assert obs.shape == (10, 5)
    assert list(env.unwrapped.action_type.target_speeds) == pytest.approx(HIGHWAY_TARGET_SPEEDS)
    assert HIGHWAY_TARGET_SPEEDS[0] == 5.0 and HIGHWAY_TARGET_SPEEDS[-1] == 32.0
    assert len(HIGHWAY_TARGET_SPEEDS) == 9
    assert info["knobs"]["vehicles_density"] == 1.0


def test_ranges_are_drawn_per_episode_and_seeded():
    config = EnvConfig(vehicles_density=(0.5, 2.0), ego_spacing=(1.0, 3.0), initial_lane=(1, 2))
    env = make_env(config)
    draws = [env.reset(seed=s)[1]["knobs"] for s in range(8)]
    assert all(0.5 <= d["vehicles_density"] <= 2.0 for d in draws)
    assert all(d["initial_lane_id"] in (1, 2) for d in draws)
    assert len({round(d["vehicles_density"], 6) for d in draws}) == 8
    assert env.reset(seed=3)[1]["knobs"] == draws[3]  # the same seed, the same episode
    for seed in range(4):
        env.reset(seed=seed)
        base = env.unwrapped
        assert base.vehicle.lane_index[2] == base.config["initial_lane_id"]


def test_initial_spacing_scales_the_distances_to_the_ego():
    def distances(spacing):
        env = make_env(EnvConfig(initial_spacing=spacing, vehicles_count=10))
        env.reset(seed=5)
        base = env.unwrapped
        ego = base.vehicle.position[0]
        return np.array(
            sorted(v.position[0] - ego for v in base.road.vehicles if v is not base.vehicle)
        )

    np.testing.assert_allclose(distances(2.0), 2.0 * distances(1.0), rtol=1e-9)


def test_roundabout_and_bad_knobs():
    env = make_env(EnvConfig(env="roundabout"))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (10, 5) and env.unwrapped.spec.id == "roundabout-v0"
    with pytest.raises(ValueError, match="apply to the highway"):
        EnvConfig(env="roundabout", ego_spacing=3.0)
    with pytest.raises(ValueError, match="vehicles_density must be > 0"):
        EnvConfig(vehicles_density=(2.0, 1.0))
    with pytest.raises(ValueError, match="initial_lane 4 is not a lane of a 4-lane road"):
        EnvConfig(initial_lane=4)
    with pytest.raises(ValueError, match="env must be"):
        EnvConfig(env="parking")


def test_the_dilu_preset_is_dilus_setting_with_the_training_spaces():
    dilu = preset("dilu")
    env = make_env(dilu)
    obs, info = env.reset(seed=0)
    base = env.unwrapped
    assert base.spec.id == "highway-v0"
    assert (base.config["lanes_count"], base.config["duration"]) == (4, 30)
    assert (base.config["vehicles_density"], base.config["ego_spacing"]) == (2.0, 4.0)
    assert info["knobs"]["vehicles_density"] == 2.0
    assert list(base.action_type.target_speeds) == pytest.approx(HIGHWAY_TARGET_SPEEDS)
    trained = make_env()  # a DQN trained on the default setting can drive it
    assert obs.shape == trained.observation_space.shape == (10, 5)
    assert env.action_space.n == trained.action_space.n == 5
    assert preset("train") == EnvConfig()


def test_a_preset_is_a_copy_and_an_unknown_one_names_the_known():
    dilu = preset("dilu")
    dilu.vehicles_density = 1.0
    dilu.extra["x"] = 1
    assert PRESETS["dilu"].vehicles_density == 2.0 and PRESETS["dilu"].extra == {}
    with pytest.raises(ValueError, match=r"unknown env preset 'DiLu'; known presets: train, dilu"):
        preset("DiLu")


@pytest.mark.slow  # a Python process of its own, to see what its imports load
def test_the_processes_that_make_no_env_do_not_import_the_simulator():
    """The study, its asynchronous runs' driver and the sweep read ``EnvConfig`` and the arms
    but make no env: highway-env (it imports pandas, matplotlib and pygame, more than a second
    of CPU in every such process) is loaded by the first env made, and the oracle's observer
    with it. Then an env is made there as anywhere else."""
    heavy = ["highway_env", "pandas", "matplotlib", "pygame"]
    code = (
        "import sys\n"
        "import trainer.study.__main__, trainer.study.async_run, trainer.sweep.__main__\n"
        "import trainer.observation, trainer.study.cost, trainer.teaching.demonstrations\n"
        f"print(sorted(m for m in {heavy!r} if m in sys.modules))\n"
        "from trainer.envs import make_env\n"
        "from trainer.observation import OracleObserver\n"
        "env = make_env()\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(obs.shape, OracleObserver(env).observe()['env'])\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.splitlines() == ["[]", "(10, 5) highway"], done.stdout
