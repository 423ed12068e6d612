"""The oracle observer builds valid wire requests from real highway-env envs."""

from __future__ import annotations

import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("highway_env")

import numpy as np  # noqa: E402

from oracle_service.contract.schemas import Observation  # noqa: E402
from oracle_service.domain.prompts import build_prompt  # noqa: E402
from oracle_service.domain.scene import analyse  # noqa: E402
from trainer.observation import OracleObserver  # noqa: E402


@pytest.mark.parametrize(
    ("env_id", "config", "steps"),
    [
        ("roundabout-v0", {}, 60),
        ("highway-fast-v0", {"lanes_count": 3, "vehicles_density": 1.5}, 60),
        ("highway-fast-v0", {"lanes_count": 6, "vehicles_density": 1.0}, 30),
    ],
)
def test_observer_requests_validate_and_describe(env_id, config, steps):
    env = gym.make(env_id, config=config)
    env.reset(seed=3)
    observer = OracleObserver(env)
    rng = np.random.default_rng(0)
    last = None
    for _ in range(steps):
        body = observer.observe(last)
        assert len(body["kinematics"]) == 15 and len(body["vehicle_lanes"]) == 15
        # Built without pandas, yet what highway-env's own observer gives (which rounds to
        # float32; ours keep float64).
        np.testing.assert_allclose(
            np.array(body["kinematics"]), observer._observer.observe(), rtol=1e-6, atol=1e-5
        )
        # And exactly the floats of highway-env's own records, which it builds with to_dict.
        ego = observer._observer.observer_vehicle
        vehicles = observer._observed_vehicles()
        records = [ego.to_dict()] + [v.to_dict(ego) for v in vehicles]
        expected = [[float(r[f]) for f in ("presence", "x", "y", "vx", "vy")] for r in records]
        assert body["kinematics"][: len(expected)] == expected
        obs = Observation(**body)
        scene = analyse(obs)
        assert scene.ego_lane == body["ego_lane"]
        assert scene.lanes_count == (
            2 if env_id.startswith("roundabout") else config["lanes_count"]
        )
        text = build_prompt(scene, "full").user
        assert text.rstrip().endswith("Final decision: <final decision>")
        last = int(rng.integers(5))
        _, _, terminated, truncated, _ = env.step(last)
        if terminated or truncated:
            env.reset()
            last = None
    env.close()


def test_observer_refuses_unknown_env_and_bad_rows():
    env = gym.make("merge-v1")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"no oracle prompt for env .*Merge"):
        OracleObserver(env)
    highway = gym.make("highway-fast-v0")
    with pytest.raises(ValueError, match=r"rows must be in 1\.\.15"):
        OracleObserver(highway, rows=16)
