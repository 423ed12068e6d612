"""The rule-based careful driver on hand-made scenes, and a short drive on real highway-env."""

from __future__ import annotations

import pytest

from oracle_service.contract.schemas import Action, Observation
from oracle_service.domain.heuristic import HIGHWAY, Decision, decide
from oracle_service.domain.scene import Scene, analyse

LANE = 4.0  # [m]


def highway(
    ego_lane: int,
    speed: float,
    others: list[tuple[int, float, float]] = (),  # (lane, dx, other's speed)
    lanes: int = 4,
    last_action: str | None = None,
) -> Scene:
    """A highway scene: the ego at x = 100 in ``ego_lane``; others by lane, gap offset, speed."""
    rows = [[1.0, 100.0, ego_lane * LANE, speed, 0.0]]
    for lane, dx, other_speed in others:
        rows.append([1.0, dx, (lane - ego_lane) * LANE, other_speed - speed, 0.0])
    obs = Observation(env="highway", kinematics=rows, lanes_count=lanes, last_action=last_action)
    return analyse(obs)


def test_decision_is_a_frozen_action_with_a_reason() -> None:
    decision = decide(highway(1, 25.0))
    assert isinstance(decision, Decision)
    assert isinstance(decision.action, Action)
    assert decision.reason and isinstance(decision.reason, str)
    with pytest.raises(AttributeError):
        decision.action = Action.IDLE  # type: ignore[misc]


@pytest.mark.parametrize("lane", [0, 1, 3])
def test_empty_road_speeds_up(lane: int) -> None:
    assert decide(highway(lane, 22.0)).action is Action.FASTER


def test_no_faster_at_cruise_speed_on_an_empty_road() -> None:
    assert decide(highway(1, HIGHWAY.cruise_speed + 1.0)).action is Action.IDLE


@pytest.mark.parametrize(
    ("dx", "leader_speed"),
    [(15.0, 20.0), (20.0, 15.0), (30.0, 10.0), (40.0, 5.0), (12.0, 25.0)],
)
def test_slow_leader_close_ahead_slows_down(dx: float, leader_speed: float) -> None:
    # Every neighbour lane is blocked alongside, so braking is the only answer.
    others = [(1, dx, leader_speed), (0, 0.0, 25.0), (2, 0.0, 25.0)]
    decision = decide(highway(1, 25.0, others))
    assert decision.action is Action.SLOWER, decision.reason
    assert "slow down" in decision.reason


def test_slow_vehicle_behind_the_leader_is_seen() -> None:
    # The leader keeps the speed, but a stopped car sits 45 m further: a jam wave ahead.
    others = [(1, 40.0, 25.0), (1, 85.0, 0.0), (0, 0.0, 25.0), (2, 0.0, 25.0)]
    assert decide(highway(1, 25.0, others)).action is Action.SLOWER


def test_leader_at_a_safe_distance_at_same_speed_is_followed() -> None:
    others = [(1, 45.0, 25.0), (0, 0.0, 25.0), (2, 0.0, 25.0)]
    assert decide(highway(1, 25.0, others)).action in (Action.IDLE, Action.FASTER)


@pytest.mark.parametrize(("gap", "slows"), [(18.0, True), (26.0, False)])
def test_time_gap_to_an_equally_fast_leader(gap: float, slows: bool) -> None:
    # At 20 m/s the ego keeps the 6 m margin plus min_headway (0.8 s): 22 m. A closer leader
    # at the same speed makes it slow down; a leader just beyond that is followed, not braked for.
    assert HIGHWAY.min_gap + 20.0 * HIGHWAY.min_headway == pytest.approx(22.0)
    others = [(1, gap + 5.0, 20.0), (0, 0.0, 20.0), (2, 0.0, 20.0)]
    decision = decide(highway(1, 20.0, others))
    assert (decision.action is Action.SLOWER) is slows, decision.reason
    if not slows:
        # ... and not sped up either: 1.2 s must remain at the higher speed.
        assert decision.action is Action.IDLE, decision.reason


def test_far_leader_at_same_speed_lets_the_ego_speed_up() -> None:
    others = [(1, 120.0, 22.0)]
    assert decide(highway(1, 18.0, others)).action is Action.FASTER


@pytest.mark.parametrize(("free_lane", "expected"), [(0, Action.LANE_LEFT), (2, Action.LANE_RIGHT)])
def test_blocked_lane_with_a_free_safe_neighbour_changes_to_it(
    free_lane: int, expected: Action
) -> None:
    blocked = 2 - free_lane  # the other neighbour lane gets a car alongside
    others = [(1, 30.0, 15.0), (blocked, 0.0, 22.0)]
    decision = decide(highway(1, 22.0, others))
    assert decision.action is expected, decision.reason
    assert f"lane {free_lane}" in decision.reason


def test_blocked_lane_but_neighbour_has_close_fast_follower_keeps_lane() -> None:
    # Lane 2 is empty ahead, but a car 10 m behind comes up 8 m/s faster; lane 0 has a car
    # alongside. The ego must not cut in front of the fast follower.
    others = [(1, 30.0, 15.0), (2, -15.0, 30.0), (0, 0.0, 22.0)]
    decision = decide(highway(1, 22.0, others))
    assert decision.action not in (Action.LANE_LEFT, Action.LANE_RIGHT), decision.reason


def test_neighbour_lane_with_close_leader_is_not_taken() -> None:
    others = [(1, 30.0, 15.0), (2, 8.0, 22.0), (0, 0.0, 22.0)]
    decision = decide(highway(1, 22.0, others))
    assert decision.action not in (Action.LANE_LEFT, Action.LANE_RIGHT), decision.reason


def test_no_lane_change_when_the_current_lane_is_not_blocked() -> None:
    others = [(1, 150.0, 30.0)]
    assert decide(highway(1, 25.0, others)).action not in (Action.LANE_LEFT, Action.LANE_RIGHT)


def test_no_lane_change_when_neighbour_is_no_better() -> None:
    others = [(1, 30.0, 18.0), (2, 32.0, 18.0), (0, 31.0, 18.0)]
    assert decide(highway(1, 22.0, others)).action not in (Action.LANE_LEFT, Action.LANE_RIGHT)


def test_no_new_lane_change_right_after_one() -> None:
    # The same scene as the free-neighbour case, but the ego has just changed lanes.
    others = [(1, 30.0, 15.0), (0, 0.0, 22.0)]
    assert decide(highway(1, 22.0, others)).action is Action.LANE_RIGHT
    again = decide(highway(1, 22.0, others, last_action="LANE_LEFT"))
    assert again.action not in (Action.LANE_LEFT, Action.LANE_RIGHT), again.reason


@pytest.mark.parametrize(("lane", "forbidden"), [(0, Action.LANE_LEFT), (3, Action.LANE_RIGHT)])
@pytest.mark.parametrize("leader_speed", [5.0, 15.0, 20.0])
def test_never_leaves_the_road(lane: int, forbidden: Action, leader_speed: float) -> None:
    inner = 1 if lane == 0 else 2
    for inner_dx in (0.0, 200.0):  # the only neighbour blocked or free
        scene = highway(lane, 25.0, [(lane, 25.0, leader_speed), (inner, inner_dx, 25.0)])
        assert decide(scene).action is not forbidden


def test_one_lane_road_never_changes_lanes() -> None:
    scene = highway(0, 25.0, [(0, 20.0, 10.0)], lanes=1)
    assert decide(scene).action is Action.SLOWER


def test_brakes_even_with_a_follower_when_the_front_is_critical() -> None:
    others = [(1, 8.0, 15.0), (1, -8.0, 25.0), (0, 0.0, 25.0), (2, 0.0, 25.0)]
    assert decide(highway(1, 25.0, others)).action is Action.SLOWER


def test_does_not_brake_hard_in_front_of_a_close_fast_follower_without_need() -> None:
    # Leader a bit close but not critical; a follower 4 m behind closes at 4 m/s.
    others = [(1, 30.0, 22.0), (1, -9.0, 26.0), (0, 0.0, 22.0), (2, 0.0, 22.0)]
    decision = decide(highway(1, 22.0, others))
    assert decision.action is not Action.SLOWER, decision.reason


def test_vehicle_cutting_in_counts_as_leader() -> None:
    # A car in lane 2, 12 m ahead and much slower, moving left into the ego's lane at 3 m/s.
    rows = [[1.0, 100.0, 4.0, 25.0, 0.0], [1.0, 12.0, 3.0, -8.0, -3.0]]
    scene = analyse(Observation(env="highway", kinematics=rows, lanes_count=4))
    assert scene.vehicles[0].lane == 2
    assert scene.current.leader is None  # the lane view alone does not see it yet
    decision = decide(scene)
    # Escaping to the free lane 0 or braking are both answers to the cut-in; keeping on is not.
    assert decision.action in (Action.SLOWER, Action.LANE_LEFT), decision.reason
    assert "leader 7 m ahead" in decision.reason
    # With lane 0 occupied alongside, braking is the answer.
    rows.append([1.0, 0.0, -4.0, 0.0, 0.0])
    scene = analyse(Observation(env="highway", kinematics=rows, lanes_count=4))
    assert decide(scene).action is Action.SLOWER


def roundabout(ego_speed: float, other: tuple[float, float, float, float] | None) -> Scene:
    """Ego entering from the south, driving towards -y; ``other`` = relative (x, y, vx, vy)."""
    rows = [[1.0, 2.0, 30.0, 0.0, -ego_speed]]
    lanes = [0]
    if other is not None:
        rows.append([1.0, *other])
        lanes.append(1)
    obs = Observation(
        env="roundabout", kinematics=rows, lanes_count=2, ego_lane=0, vehicle_lanes=lanes
    )
    return analyse(obs)


def test_roundabout_conflict_slows_down() -> None:
    # A ring vehicle 15 m ahead-right crossing the ego's path: both reach the same point.
    # Relative velocity pointing at the ego: they meet in 1.5 s.
    scene = roundabout(8.0, (15.0, -15.0, -15.0 / 1.5, 15.0 / 1.5))
    assert scene.vehicles[0].cpa_distance < 5.0
    decision = decide(scene)
    assert decision.action is Action.SLOWER
    assert "yield" in decision.reason


def test_roundabout_clear_speeds_up() -> None:
    assert decide(roundabout(8.0, None)).action is Action.FASTER
    # A vehicle far away and moving away from the ego is no conflict.
    assert decide(roundabout(8.0, (40.0, 40.0, 5.0, 5.0))).action is Action.FASTER


def test_heuristic_package_imports_no_simulator() -> None:
    import ast
    import pathlib

    import oracle_service.domain.heuristic as package

    files = sorted(pathlib.Path(package.__file__).parent.glob("*.py"))
    assert {f.name for f in files} >= {"__init__.py", "highway.py", "roundabout.py"}
    imported = {
        (node.module or "") if isinstance(node, ast.ImportFrom) else alias.name
        for path in files
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.Import | ast.ImportFrom)
        for alias in node.names
    }
    banned = ("numpy", "highway_env", "gymnasium", "torch")
    assert not any(name.split(".")[0] in banned for name in imported), imported


@pytest.mark.parametrize("env_name", ["highway", "roundabout"])
def test_drives_a_real_highway_env_episode(env_name: str) -> None:
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("highway_env")
    from trainer.observation import OracleObserver

    config: dict = {"duration": 8} if env_name == "highway" else {}
    if env_name == "highway":
        config.update({"lanes_count": 4, "vehicles_count": 15})
    env = gym.make(f"{env_name}-v0", config=config)
    observer = OracleObserver(env)
    env.reset(seed=3)
    last: str | None = None
    steps = 0
    done = False
    while not done:
        decision = decide(analyse(Observation(**observer.observe(last))))
        assert env.action_space.contains(int(decision.action))
        _, _, terminated, truncated, _ = env.step(int(decision.action))
        last = decision.action.name
        steps += 1
        done = terminated or truncated
    assert truncated and not env.unwrapped.vehicle.crashed
    assert steps >= 8
    env.close()
