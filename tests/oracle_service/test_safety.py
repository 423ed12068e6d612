"""The safety analysis (``Recommendation.unsafe``) on hand-made scenes, and against highway-env:
actions it marks unsafe must crash the simulated ego far more often than the others."""

from __future__ import annotations

import copy
import math
import random

import pytest

from oracle_service.contract.schemas import ACTION_NAMES, Action, Observation
from oracle_service.domain import heuristic
from oracle_service.domain.heuristic.safety import (
    LIMITS,
    SafetyLimits,
    highway_gaps,
    unsafe_actions,
)
from oracle_service.domain.scene import Scene, analyse
from tests.oracle_service.test_heuristic import highway

ALL = set(ACTION_NAMES)


def test_an_empty_road_has_nothing_unsafe() -> None:
    assert unsafe_actions(highway(1, 25.0)) == []
    assert unsafe_actions(highway(1, 25.0, [(1, 60.0, 25.0), (2, -40.0, 25.0)])) == []


def test_a_leader_the_ego_can_follow_makes_only_faster_unsafe() -> None:
    # 15 m gap to a leader 5 m/s slower: holding the speed keeps 2.5 m for the horizon, one
    # speed step more does not.
    assert unsafe_actions(highway(1, 25.0, [(1, 20.0, 20.0)])) == ["FASTER"]


def test_a_critical_front_leaves_out_only_the_least_risky_action() -> None:
    # 10 m to a leader 10 m/s slower (TTC 1 s): braking one step is not enough either, and a
    # lane change leaves the lane too late. Never all five: the least risky one is left out.
    scene = highway(1, 25.0, [(1, 15.0, 15.0)])
    unsafe = unsafe_actions(scene)
    assert len(unsafe) == 4 and {"IDLE", "FASTER", "SLOWER"} <= set(unsafe)
    (left_out,) = ALL - set(unsafe)
    gaps = highway_gaps(scene)
    assert gaps[Action[left_out]] == max(gaps)


@pytest.mark.parametrize(
    ("other", "unsafe"),
    [
        ((0, 0.0, 25.0), ["LANE_LEFT"]),  # alongside on the left
        ((2, 2.0, 22.0), ["LANE_RIGHT"]),  # alongside on the right
        ((0, 9.0, 18.0), ["LANE_LEFT"]),  # the left lane's leader close and slower
        ((2, -12.0, 33.0), ["LANE_RIGHT"]),  # the right lane's follower close and faster
        ((0, 40.0, 25.0), []),  # room on the left
        ((2, -40.0, 25.0), []),  # a follower far behind at the ego's speed
    ],
)
def test_lane_changes_need_room_in_the_target_lane(other, unsafe) -> None:
    assert unsafe_actions(highway(1, 25.0, [other])) == unsafe


def test_a_close_faster_follower_makes_braking_unsafe() -> None:
    # 3 m behind and 7 m/s faster: braking (or holding) is run into; a lane change is the way out.
    unsafe = unsafe_actions(highway(1, 25.0, [(1, -8.0, 32.0)]))
    assert "SLOWER" in unsafe and "IDLE" in unsafe
    assert not {"LANE_LEFT", "LANE_RIGHT"} & set(unsafe)
    # The same follower at the ego's speed is no threat.
    assert unsafe_actions(highway(1, 25.0, [(1, -12.0, 25.0)])) == []


@pytest.mark.parametrize(("lane", "off_road"), [(0, "LANE_LEFT"), (3, "LANE_RIGHT")])
def test_a_lane_change_off_the_road_is_judged_as_idle(lane, off_road) -> None:
    # highway-env ignores it (the ego keeps its lane and speed): safe where IDLE is safe ...
    assert unsafe_actions(highway(lane, 25.0)) == []
    assert unsafe_actions(highway(lane, 25.0, [(lane, 20.0, 20.0)])) == ["FASTER"]
    # ... and unsafe where holding the speed is.
    critical = unsafe_actions(highway(lane, 25.0, [(lane, 15.0, 15.0)]))
    assert off_road in critical and "IDLE" in critical


def test_a_one_lane_road() -> None:
    scene = highway(0, 25.0, [(0, 15.0, 15.0)], lanes=1)
    gaps = highway_gaps(scene)
    assert gaps[Action.LANE_LEFT] == gaps[Action.LANE_RIGHT] == gaps[Action.IDLE]
    assert unsafe_actions(scene) == ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER"]  # not SLOWER


def test_names_are_in_action_order_and_never_all_five() -> None:
    rng = random.Random(1)
    seen_four = False
    for _ in range(2000):
        lane = rng.randrange(4)
        others = [
            (rng.randrange(4), rng.uniform(-25.0, 25.0), rng.uniform(10.0, 35.0))
            for _ in range(rng.randrange(1, 8))
        ]
        unsafe = unsafe_actions(highway(lane, rng.uniform(15.0, 30.0), others))
        assert unsafe == sorted(unsafe, key=ACTION_NAMES.index)
        assert len(set(unsafe)) == len(unsafe) < 5 and set(unsafe) <= ALL
        seen_four = seen_four or len(unsafe) == 4
    assert seen_four


def test_the_closed_form_gap_matches_a_stepped_simulation_of_the_same_model() -> None:
    # Braking behind a leader that is slower than the ego but faster than its target speed:
    # the smallest gap is inside the horizon, where the two speeds meet.
    v, leader, dx = 25.0, 23.0, 12.0
    gaps = highway_gaps(highway(1, v, [(1, dx, leader)]))
    dt, lag = 0.001, LIMITS.speed_lag
    for action, target in ((Action.SLOWER, v - LIMITS.speed_step), (Action.FASTER, v + 3.4)):
        speed, gap, smallest = v, dx - 5.0, math.inf
        for _ in range(round(LIMITS.horizon / dt)):
            speed += (target - speed) / lag * dt
            gap += (leader - speed) * dt
            smallest = min(smallest, gap)
        assert gaps[action] == pytest.approx(smallest, abs=0.01)


def test_limits_are_the_hard_ones() -> None:
    # Looser than the careful driver's margins: it leaves a 25 m gap to a slower leader (by a
    # lane change here) long before holding the speed is unsafe.
    scene = highway(1, 25.0, [(1, 30.0, 20.0)])
    assert heuristic.decide(scene).action not in (Action.IDLE, Action.FASTER)
    assert unsafe_actions(scene) == []
    assert unsafe_actions(scene, SafetyLimits(horizon=6.0)) == ["IDLE", "FASTER"]


def ring(
    ego: tuple[float, float, float, float], others: list[tuple[float, float, float, float, int]]
) -> Scene:
    """A roundabout scene from absolute states: ``ego`` (x, y, vx, vy) in lane 0 before the
    ring or lane 1 on it (by its radius), ``others`` (x, y, vx, vy, lane)."""
    ex, ey, evx, evy = ego
    ego_lane = 1 if math.hypot(ex, ey) < 27.0 else 0
    rows = [[1.0, ex, ey, evx, evy]]
    rows += [[1.0, x - ex, y - ey, vx - evx, vy - evy] for x, y, vx, vy, _ in others]
    lanes = [ego_lane] + [lane for *_, lane in others]
    obs = Observation(
        env="roundabout", kinematics=rows, lanes_count=2, ego_lane=ego_lane, vehicle_lanes=lanes
    )
    return analyse(obs)


def on_ring(radius: float, angle: float, speed: float, lane: int) -> tuple:
    """A vehicle going anticlockwise round the ring at ``angle`` [rad]."""
    return (
        radius * math.cos(angle),
        radius * math.sin(angle),
        -speed * math.sin(angle),
        speed * math.cos(angle),
        lane,
    )


ENTRY = (2.0, 32.0, 0.0, -8.0)  # 8 m from the ring, towards its centre at 8 m/s: there in 1 s
ENTRY_ANGLE = math.atan2(32.0, 2.0)


def test_roundabout_merging_in_front_of_ring_traffic() -> None:
    # An outer-lane vehicle at 15 m/s reaches the ego's entry in 1 s, as the ego does.
    reaching = on_ring(24.0, ENTRY_ANGLE - 15.0 / 24.0, 15.0, 1)
    unsafe = unsafe_actions(ring(ENTRY, [reaching]))
    # Slowing down (to a stop) yields; before the ring a lane change is an IDLE.
    assert unsafe == ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER"]
    # The inner lane's traffic is one lane away from the merge; ring traffic 3 s away is none.
    inner = on_ring(20.0, ENTRY_ANGLE - 15.0 / 20.0, 15.0, 0)
    later = on_ring(24.0, ENTRY_ANGLE - 3 * 15.0 / 24.0, 15.0, 1)
    assert unsafe_actions(ring(ENTRY, [inner, later])) == []
    assert unsafe_actions(ring(ENTRY, [])) == []


def test_roundabout_on_the_ring() -> None:
    ego = on_ring(24.0, 0.0, 12.0, 1)[:4]
    # Somebody alongside in the inner lane: only the lane change into it is unsafe.
    assert unsafe_actions(ring(ego, [on_ring(20.0, 0.0, 12.0, 0)])) == ["LANE_LEFT"]
    # A vehicle standing 10 m ahead in the ego's lane: nothing but braking (the least risky)
    # is left.
    stopped = (24.0, 10.0, 0.0, 0.0, 1)
    assert unsafe_actions(ring(ego, [stopped])) == ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER"]
    # Oncoming traffic passing on the side (the exit lane beside the entry) is no conflict,
    # though their centres pass 3.5 m apart; the same vehicle in the ego's path is.
    far = (2.0, 45.0, 0.0, -8.0)
    assert unsafe_actions(ring(far, [(5.5, 33.0, 0.0, 12.0, 0)])) == []
    assert "IDLE" in unsafe_actions(ring(far, [(2.5, 33.0, 0.0, 12.0, 0)]))


# --- Against highway-env -------------------------------------------------------------------


def _crashes(env, action: int, seconds: int) -> bool:
    """Whether the ego crashes within ``seconds`` of executing ``action`` now and IDLE after,
    on a copy of ``env`` (highway-env's own dynamics: IDM and MOBIL drivers around it)."""
    sim = copy.deepcopy(env)
    for k in range(seconds):
        sim._simulate(action if k == 0 else int(Action.IDLE))  # one decision period (1 s)
        if sim.vehicle.crashed:
            return True
    return False


DENSITY = 2.5  # highway-env's vehicles_density: dense traffic, so that risky states occur
STATES = 70  # recorded states, 5 actions each: 63 marked samples (>= 50 with a margin), 287
# unmarked; their rates' 95% Wilson bounds 0.75 and 0.080, 9x apart where 5x is asked
EPISODE_STEPS = 20  # [s] at most per episode (one state per decision)
RANDOM_SHARE = 0.4  # of the driving actions; the rest are the careful driver's
CRASH_WINDOW = 3  # [s] the candidate action for 1 s, then IDLE


@pytest.mark.slow
def test_actions_marked_unsafe_crash_far_more_often_in_highway_env(tmp_path) -> None:
    """Record states of real highway-env driving (dense traffic, part random actions), and at
    each one execute every action on a copy of the env, then IDLE, for 3 s: the actions the
    analysis marks unsafe must lead to a crash far more often than the others.

    Measured (these seeds): 70 states, 63 marked samples crash 0.86, 287 unmarked crash 0.049
    (100 states, 40 % more CPU: 99 marked crash 0.87, 401 unmarked 0.06). Over 2,000 states
    recorded the same way (density 2.5, 15 vehicles): 2,005 marked crash 0.87, 7,995 unmarked
    0.059; per action 0.80 (SLOWER) to 0.92 (FASTER). The same recording on roundabout-v0
    (1,000 states, too slow for a test, and the one its merge windows were chosen on, so
    in-sample): 337 marked crash 0.31, 4,663 unmarked 0.019."""
    pytest.importorskip("highway_env")
    from fastapi.testclient import TestClient

    from oracle_service.http.app import create_app
    from oracle_service.settings import Settings
    from trainer.envs import EnvConfig, make_env
    from trainer.observation import OracleObserver

    env = make_env(EnvConfig(vehicles_density=DENSITY, vehicles_count=10))
    observer = OracleObserver(env)
    rng = random.Random(0)
    samples = {True: 0, False: 0}  # by marked unsafe or not
    crashes = {True: 0, False: 0}
    recorded: list[tuple[dict, list[str]]] = []
    episode = 0
    while len(recorded) < STATES:
        env.reset(seed=episode)
        episode += 1
        last: int | None = None
        for _ in range(EPISODE_STEPS):
            body = observer.observe(last)
            scene = analyse(Observation(**body))
            unsafe = unsafe_actions(scene)
            recorded.append((body, unsafe))
            for action in Action:
                marked = action.name in unsafe
                samples[marked] += 1
                crashes[marked] += _crashes(env.unwrapped, int(action), CRASH_WINDOW)
            if rng.random() < RANDOM_SHARE:
                last = rng.randrange(len(Action))
            else:
                last = int(heuristic.decide(scene).action)
            _, _, terminated, truncated, _ = env.step(last)
            if terminated or truncated or len(recorded) == STATES:
                break
    env.close()
    rate = {marked: crashes[marked] / max(samples[marked], 1) for marked in (True, False)}
    print(f"marked {samples[True]} crash rate {rate[True]:.3f}; unmarked {samples[False]} "
          f"crash rate {rate[False]:.3f}")  # fmt: skip
    assert samples[True] >= 50
    assert rate[True] >= 0.5 and rate[True] >= 5 * rate[False]

    # The service gives the same analysis for these states, in one batch.
    app = create_app(Settings(cache_dir=tmp_path / "cache", chain="cache,heuristic"))
    with TestClient(app) as http:
        items = [body for body, _ in recorded]
        answers = http.post("/recommend/batch", json={"items": items}).json()["items"]
    assert [a["unsafe"] for a in answers] == [unsafe for _, unsafe in recorded]
