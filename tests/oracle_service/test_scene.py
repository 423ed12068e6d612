"""Scene analysis on hand-made scenes and on real highway-env observations."""

from __future__ import annotations

import math

import pytest

from oracle_service.contract.schemas import Observation
from oracle_service.domain.scene import VEHICLE_LENGTH, analyse


def scene_of(rows, **kw):
    return analyse(Observation(env=kw.pop("env", "highway"), kinematics=rows, **kw))


def test_leader_and_follower_in_each_lane():
    # Ego in lane 1 (y = 4) at 25 m/s.
    s = scene_of(
        [
            [1, 200.0, 4.0, 25.0, 0.0],
            [1, 30.0, 0.0, -5.0, 0.0],  # lane 1, 30 m ahead, 5 m/s slower
            [1, 60.0, 0.0, 0.0, 0.0],  # lane 1, further ahead
            [1, -20.0, 0.0, 3.0, 0.0],  # lane 1, behind, faster
            [1, 10.0, -4.0, 0.0, 0.0],  # lane 0, ahead
            [1, -8.0, 4.0, 0.0, 0.0],  # lane 2, behind, same speed
            [0, 0.0, 0.0, 0.0, 0.0],  # padding
        ]
    )
    assert s.ego_lane == 1
    assert s.ego_speed == pytest.approx(25.0)
    assert s.lanes_count == 4
    assert len(s.vehicles) == 5

    lead = s.current.leader
    assert lead.row == 1
    assert lead.gap == pytest.approx(30.0 - VEHICLE_LENGTH)
    assert lead.relative_speed == pytest.approx(-5.0)
    assert lead.time_headway == pytest.approx(25.0 / 25.0)
    assert lead.ttc == pytest.approx(25.0 / 5.0)
    assert s.current.ahead == 2 and s.current.behind == 1

    follow = s.current.follower
    assert follow.row == 3
    assert follow.gap == pytest.approx(15.0)
    assert follow.time_headway == pytest.approx(15.0 / 28.0)  # over the follower's own speed
    assert follow.ttc == pytest.approx(15.0 / 3.0)

    assert s.left.index == 0 and s.left.leader.row == 4 and s.left.follower is None
    assert s.right.index == 2 and s.right.follower.row == 5
    assert s.right.follower.ttc == math.inf  # same speed: not closing
    assert s.lane(3).leader is None and s.lane(3).follower is None
    assert s.lane(4) is None and s.lane(-1) is None


def test_edges_have_no_lane_beyond():
    left_edge = scene_of([[1, 0.0, 0.0, 20.0, 0.0]])
    assert left_edge.ego_lane == 0 and left_edge.left is None and left_edge.right.index == 1
    right_edge = scene_of([[1, 0.0, 12.0, 20.0, 0.0]])
    assert right_edge.ego_lane == 3 and right_edge.right is None
    one_lane = scene_of([[1, 0.0, 0.0, 20.0, 0.0]], lanes_count=1)
    assert one_lane.left is None and one_lane.right is None


def test_overlap_gives_negative_gap_and_zero_ttc():
    s = scene_of([[1, 0.0, 0.0, 20.0, 0.0], [1, 3.0, 0.0, -1.0, 0.0]])
    assert s.current.leader.gap == pytest.approx(-2.0)
    assert s.current.leader.ttc == 0.0


def test_stated_lanes_win_over_positions():
    # A vehicle half-way through a lane change (y = +2 m from ego) is where its lane says.
    rows = [[1, 0.0, 4.0, 20.0, 0.0], [1, 15.0, 2.2, 0.0, 0.5]]
    assert scene_of(rows).vehicles[0].lane == 2
    assert scene_of(rows, vehicle_lanes=[1, 1]).vehicles[0].lane == 1


def test_closest_point_of_approach():
    # A vehicle 20 m ahead and 10 m to the side, crossing our path at 10 m/s relative.
    s = scene_of(
        [[1, 0.0, 40.0, 0.0, -8.0], [1, -10.0, -20.0, 10.0, 8.0]],
        env="roundabout",
        ego_lane=0,
        vehicle_lanes=[0, 1],
    )
    v = s.vehicles[0]
    # Relative motion (-10,-20) + t (10, 8): closest at t = (100 + 160) / 164.
    t = 260.0 / 164.0
    assert v.cpa_time == pytest.approx(t)
    assert v.cpa_distance == pytest.approx(math.hypot(-10 + 10 * t, -20 + 8 * t))
    # Heading is -y: "ahead" is projected on it, so 20 m along -y is 20 m ahead.
    assert v.dx == pytest.approx(20.0)
    assert s.ego_heading == pytest.approx(-math.pi / 2)


def test_roundabout_lanes_come_from_the_request():
    s = scene_of(
        [[1, 0.0, 24.0, -8.0, 0.0], [1, -6.0, -2.0, 0.0, 0.0], [1, 10.0, -4.0, 0.0, 0.0]],
        env="roundabout",
        ego_lane=1,
        vehicle_lanes=[1, 1, 0],
    )
    assert s.ego_lane == 1 and s.lanes_count == 2
    # Ego heads along -x, so the vehicle at dx = -6 is 6 m ahead.
    assert s.current.leader.row == 1
    assert s.left.leader is None and s.left.follower.row == 2


@pytest.mark.slow  # the real simulator over hundreds of steps (14 s on CI)
@pytest.mark.parametrize(("env_id", "steps_wanted"), [("highway-fast-v0", 200), ("highway-v0", 30)])
def test_lanes_match_highway_env_over_random_driving(env_id, steps_wanted):
    """Over random steps, every observed vehicle gets the lane highway-env reports. highway-v0
    simulates 15 frames an action (highway-fast-v0: 5), 0.3 s of CPU a step: 30 of its steps
    (14 vehicles each, 420 compared, over 7 episodes of these seeds) beside the fast env's 200."""
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("highway_env")
    import numpy as np

    from trainer.observation import OracleObserver

    env = gym.make(env_id, config={"lanes_count": 4, "vehicles_density": 2.0, "duration": 40})
    env.reset(seed=7)
    observer = OracleObserver(env)
    rng = np.random.default_rng(11)
    checked = steps = 0
    while steps < steps_wanted:
        body = observer.observe()
        truth = body.pop("vehicle_lanes")
        body.pop("ego_lane")  # the scene must find the lanes from positions alone
        scene = analyse(Observation(**body))
        assert scene.ego_lane == truth[0], f"step {steps}: ego"
        for v in scene.vehicles:
            assert v.lane == truth[v.row], f"step {steps} row {v.row}: {body['kinematics'][v.row]}"
            checked += 1
        _, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        steps += 1
        if terminated or truncated:
            env.reset()
    env.close()
    assert checked > 5 * steps_wanted  # dense traffic: many vehicles per step were compared
