"""The demo's step table reads the ego's lane, speed, gap ahead and TTC from the simulator
(the trainer imports no service code but the wire contract): the same figures the oracle's
scene analysis gives for the observation it is sent."""

from __future__ import annotations

import math

import gymnasium as gym
import pytest

from oracle_service.contract.schemas import ACTION_NAMES, Observation
from oracle_service.domain import heuristic
from oracle_service.domain.scene import analyse
from trainer.demo_episode import DEMO_CONFIG, ego_view
from trainer.observation import OracleObserver


@pytest.mark.slow  # highway-env episodes, 5 s of CPU each
@pytest.mark.parametrize("seed", [0, 3])
def test_the_simulators_view_is_the_scenes(seed: int) -> None:
    env = gym.make("highway-v0", config=DEMO_CONFIG)
    env.reset(seed=seed)
    observer = OracleObserver(env)
    last: str | None = None
    leaders = 0
    try:
        for _ in range(20):
            scene = analyse(Observation(**observer.observe(last)))
            ego = ego_view(env)
            assert ego["lane"] == scene.ego_lane
            assert ego["speed"] == pytest.approx(scene.ego_speed, abs=1e-6)
            leader = scene.current.leader
            if leader is not None and abs(leader.gap) < 100:  # within what the ego observes
                leaders += 1
                assert ego["gap"] == pytest.approx(leader.gap, abs=1e-6)
                if math.isinf(leader.ttc):
                    assert ego["ttc"] is None
                else:
                    assert ego["ttc"] == pytest.approx(leader.ttc, rel=1e-6)
            action = int(heuristic.decide(scene).action)
            _, _, terminated, truncated, _ = env.step(action)
            last = ACTION_NAMES[action]
            if terminated or truncated:
                break
    finally:
        env.close()
    assert leaders > 0  # the dense demo setting always has someone ahead at some point
