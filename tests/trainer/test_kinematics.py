"""The agent's numpy Kinematics observation is highway-env's own, bit for bit."""

from __future__ import annotations

import pytest

pytest.importorskip("highway_env")

import numpy as np
from highway_env.envs.common.observation import KinematicObservation
from highway_env.vehicle.objects import Obstacle

from trainer.envs import EnvConfig, make_env
from trainer.kinematics import NumpyKinematics, numpy_kinematics, supports


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize(
    ("config", "states"),
    [
        (EnvConfig(), 30),
        # Ranges drawn per episode; initial_spacing re-observes after the reset; 3 vehicles:
        # padding rows.
        (EnvConfig(vehicles_density=(0.5, 2.0), initial_spacing=(1.0, 2.0), vehicles_count=3), 30),
        (EnvConfig(env="roundabout", agent_vehicles=15), 20),
        (EnvConfig(lanes_count=3, vehicles_density=2.0, initial_lane=2, agent_vehicles=15), 15),
    ],
    ids=["train", "ranges-padding", "roundabout", "dense-3-lanes"],
)
def test_seeded_episodes_are_the_same_with_either_observation(config, states):
    """Two envs on the same seeds and actions, one observing through highway-env's pandas code,
    one through numpy: the same observations (bytes), rewards and episode ends, over episodes
    of seeds 0, 1, ...; and at every state the numpy twin of highway-env's own observer gives
    its array."""
    theirs = make_env(config, numpy_observation=False)
    ours = make_env(config)
    rng = np.random.default_rng(0)
    seed, ended = 0, True
    for _ in range(states):
        if ended:
            a, _ = theirs.reset(seed=seed)
            b, _ = ours.reset(seed=seed)
            seed += 1
            assert type(theirs.unwrapped.observation_type) is KinematicObservation
            assert type(ours.unwrapped.observation_type) is NumpyKinematics
            assert _same(a, b)
        twin = NumpyKinematics.replacing(theirs.unwrapped.observation_type)
        assert _same(twin.observe(), theirs.unwrapped.observation_type.observe())
        action = int(rng.integers(5))
        a, reward_a, *ends_a, _ = theirs.step(action)
        b, reward_b, *ends_b, _ = ours.step(action)
        assert _same(a, b) and reward_a == reward_b and ends_a == ends_b
        ended = any(ends_a)
    theirs.close()
    ours.close()


@pytest.mark.parametrize(
    "options",
    [
        {"absolute": True, "normalize": False, "clip": False},
        {"features": ["vy", "presence", "x"], "see_behind": True, "vehicles_count": 12},
        {"features_range": {"x": [-50, 50], "vx": [-10, 10]}, "vehicles_count": 4},
        {"normalize": True, "clip": False, "include_obstacles": False, "vehicles_count": 1},
    ],
)
def test_observer_options_give_highway_envs_arrays(options):
    env = make_env(EnvConfig(vehicles_density=2.0))
    env.reset(seed=5)
    observer = KinematicObservation(env.unwrapped, **options)
    twin = NumpyKinematics.replacing(observer)
    for _ in range(15):
        assert _same(twin.observe(), observer.observe())
        env.step(1)
    env.close()


def test_an_obstacle_in_view_is_observed_by_highway_envs_code():
    env = make_env()
    env.reset(seed=1)
    base = env.unwrapped
    ego = base.vehicle
    obstacle = Obstacle(base.road, ego.position + np.array([3.0, 0.0]))
    base.road.objects.append(obstacle)
    theirs = KinematicObservation(base, features=["presence", "x", "y", "vx", "vy"])
    close = base.road.close_objects_to(ego, base.PERCEPTION_DISTANCE, count=4, see_behind=False)
    assert obstacle in close  # among the rows observed: its to_dict is not a vehicle's
    twin = NumpyKinematics.replacing(theirs)
    assert _same(twin.observe(), theirs.observe())
    env.close()


def test_observations_without_a_twin_are_left_alone():
    env = make_env()
    env.reset(seed=0)
    base = env.unwrapped
    for options in ({"features": ["presence", "x", "heading"]}, {"order": "shuffled"}):
        observer = KinematicObservation(base, **options)
        assert not supports(observer)
        with pytest.raises(ValueError, match="no numpy twin"):
            NumpyKinematics.replacing(observer)
        base.observation_type = observer
        numpy_kinematics(env)
        assert base.observation_type is observer
    env.close()
