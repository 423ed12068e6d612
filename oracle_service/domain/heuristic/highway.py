"""The careful driver on the highway: safe distance, rare and double-checked lane changes.

Gaps are recomputed here from ``scene.vehicles`` over a lateral *corridor*
(:mod:`~oracle_service.domain.heuristic.corridor`: the band the ego body sweeps now or during a lane
change), so that a vehicle straddling two lanes or already moving into the ego's lane counts as
being in it; ``Scene.lanes`` only knows each vehicle's lane index.
"""

from __future__ import annotations

from dataclasses import dataclass

from oracle_service.contract.schemas import LANE_WIDTH, Action
from oracle_service.domain.heuristic.corridor import Corridor, Other, corridor, own_band
from oracle_service.domain.heuristic.decision import INF, Decision
from oracle_service.domain.scene import (
    CORRIDOR_HALF_WIDTH,
    LANE_HORIZON,
    LATERAL_LOOKAHEAD,
    SETTLED_LATERAL_SPEED,
    SETTLED_OFFSET,
    Scene,
)

LANE_CHANGES = (Action.LANE_LEFT.name, Action.LANE_RIGHT.name)


@dataclass(frozen=True, slots=True)
class HighwayParams:
    """Thresholds of the highway rules."""

    # Following distance.
    min_gap: float = 6.0  # [m] bumper-to-bumper gap never to be eaten into
    # Time gaps: 0.8 s / 1.2 s keep the lane's pace (the flow ahead sets the ego's speed) while
    # the TTC and brake-distance checks below carry the safety; 1.0 s / 1.6 s cost 0.2 m/s.
    min_headway: float = 0.8  # [s] time gap below which the ego slows down
    safe_headway: float = 1.2  # [s] time gap that must remain after speeding up
    min_ttc: float = 5.0  # [s] time to collision below which the ego slows down
    brake: float = 2.5  # [m/s²] deceleration the ego can count on (one SLOWER per second)
    max_closing: float = 6.0  # [m/s] no FASTER that would close in on a leader faster than this
    speed_step: float = 3.4  # [m/s] target-speed change of one FASTER / SLOWER
    period: float = 1.0  # [s] time until the next decision
    cruise_speed: float = 29.0  # [m/s] no FASTER at or above this speed
    # Rear threat: do not brake in front of a close, faster follower unless the front is critical.
    rear_min_ttc: float = 3.0  # [s]
    rear_min_gap: float = 5.0  # [m]
    critical_ttc: float = 2.5  # [s] the front is critical below this: brake whatever is behind
    # Lane changes.
    lane_gain: float = 3.0  # [m/s] expected speed a new lane must offer over the current one
    lane_horizon: float = LANE_HORIZON  # [s] horizon over which a lane's free gap counts as speed
    lc_front_headway: float = 1.2  # [s] time gap to the new leader right after the change
    lc_rear_headway: float = 1.0  # [s] new follower's time gap to the ego after the change
    lc_min_ttc: float = 6.0  # [s] to the new leader and from the new follower
    follower_brake: float = 2.0  # [m/s²] braking a lane change may impose on the new follower
    escape_gap: float = 0.5  # [m] gap to the current leader that must remain while moving out
    escape_time: float = 0.6  # [s] time the ego needs to move its body out of the lane
    settled_offset: float = SETTLED_OFFSET  # [m] off the lane centre the ego counts as mid change
    settled_lateral_speed: float = SETTLED_LATERAL_SPEED  # [m/s] sideways, it is mid change
    # Lateral geometry.
    corridor_half_width: float = CORRIDOR_HALF_WIDTH  # [m] half vehicle widths plus a margin
    lateral_lookahead: float = LATERAL_LOOKAHEAD  # [s] how far lateral motion is extrapolated


HIGHWAY = HighwayParams()


def _corridor(scene: Scene, low: float, high: float, p: HighwayParams) -> Corridor:
    """:func:`~oracle_service.domain.heuristic.corridor.corridor` with ``p``'s lateral geometry."""
    return corridor(scene, low, high, p.corridor_half_width, p.lateral_lookahead)


def _brake_distance(speed: float, other_speed: float, p: HighwayParams) -> float:
    """[m] distance lost while braking from ``speed`` down to ``other_speed``."""
    excess = max(speed - other_speed, 0.0)
    return excess * excess / (2.0 * p.brake)


def _front_problem(ahead: tuple[Other, ...], speed: float, headway: float, p: HighwayParams) -> str:
    """Why keeping ``speed`` for one more period is unsafe, or "" when it is safe.

    The nearest vehicle must keep the time headway; every vehicle ahead (a slow car behind the
    leader is the start of a jam wave) must leave room to brake down to its speed, braking from
    the next decision on.
    """
    for k, other in enumerate(ahead):
        gap_next = other.gap - (speed - other.speed) * p.period
        needed = p.min_gap + _brake_distance(speed, other.speed, p)
        if k == 0:
            needed += speed * headway
            if other.ttc < p.min_ttc:
                return (
                    f"leader {other.gap:.0f} m ahead closing at {other.closing:.1f} m/s "
                    f"(TTC {other.ttc:.1f} s)"
                )
        if gap_next < needed:
            who = "leader" if k == 0 else f"vehicle {k + 1} ahead in my lane"
            return (
                f"{who} {other.gap:.0f} m ahead at {other.speed:.0f} m/s, I drive "
                f"{speed:.0f} m/s (want {needed:.0f} m)"
            )
    return ""


def _lane_speed(corridor: Corridor, speed: float, p: HighwayParams) -> float:
    """[m/s] the speed the ego can expect to hold in a lane over the next few seconds."""
    expected = p.cruise_speed
    for other in corridor.ahead:
        slack = other.gap - (p.min_gap + speed * p.safe_headway)
        expected = min(expected, other.speed + max(slack, 0.0) / p.lane_horizon)
    return expected


def _lane_change_problem(corridor: Corridor, speed: float, p: HighwayParams) -> str:
    """Why moving into the corridor's lane is unsafe, or "" when both gaps are safe."""
    front = _front_problem(corridor.ahead, speed, p.lc_front_headway, p)
    leader = corridor.leader
    if not front and leader is not None and leader.ttc < p.lc_min_ttc:
        front = f"its leader is {leader.gap:.0f} m ahead (TTC {leader.ttc:.1f} s)"
    if front:
        return front
    follower = corridor.follower
    if follower is not None:
        excess = max(follower.speed - speed, 0.0)
        needed = (
            p.min_gap
            + follower.speed * p.lc_rear_headway
            + excess * excess / (2.0 * p.follower_brake)
        )
        if follower.gap < needed or follower.ttc < p.lc_min_ttc:
            return f"its follower is {follower.gap:.0f} m behind (need {needed:.0f} m)"
    return ""


def decide(scene: Scene, p: HighwayParams = HIGHWAY) -> Decision:
    """The careful driver's action on a highway ``scene``, with its reason."""
    v = scene.ego_speed
    lane = scene.ego_lane
    just_changed = scene.last_action in LANE_CHANGES

    # The band the ego body sweeps over the next period (it is heading for a lane centre).
    low, high, settled = own_band(
        scene, p.settled_offset, p.settled_lateral_speed, p.lateral_lookahead
    )
    here = _corridor(scene, low, high, p)
    leader, follower = here.leader, here.follower

    # Longitudinal assessment of the current corridor.
    danger = _front_problem(here.ahead, v, p.min_headway, p)
    critical = leader is not None and (
        leader.ttc < p.critical_ttc
        or leader.gap < p.min_gap
        or any(o.gap < _brake_distance(v, o.speed, p) + p.escape_gap for o in here.ahead)
    )
    rear_threat = follower is not None and (
        follower.ttc < p.rear_min_ttc or (follower.gap < p.rear_min_gap and follower.closing > 0)
    )

    # Lane change: only settled, not right after one (unless escaping), only if clearly better
    # or (when braking alone will not do) to escape.
    current_speed = _lane_speed(here, v, p)
    blocked = current_speed < p.cruise_speed - p.lane_gain / 2 or bool(danger)
    can_escape = leader is None or (leader.gap - leader.closing * p.escape_time >= p.escape_gap)
    if settled and blocked and can_escape and (not just_changed or critical):
        best: tuple[float, Action, str] | None = None
        for action, step in ((Action.LANE_LEFT, -1), (Action.LANE_RIGHT, 1)):
            target = lane + step
            if not 0 <= target < scene.lanes_count:
                continue
            # The target lane's own band: vehicles in it or moving into it.
            there = _corridor(scene, target * LANE_WIDTH, target * LANE_WIDTH, p)
            gain = _lane_speed(there, v, p) - current_speed
            if gain < (0.0 if critical else p.lane_gain):
                continue
            if _lane_change_problem(there, v, p):
                continue
            side = "left" if step < 0 else "right"
            why = (
                f"{danger or f'my lane only allows {current_speed:.0f} m/s'}; lane {target} "
                f"on the {side} has safe gaps ahead and behind and is {gain:.0f} m/s faster: "
                f"change {side}"
            )
            if best is None or gain > best[0]:
                best = (gain, action, why)
        if best is not None:
            return Decision(best[1], best[2])

    if danger:
        if rear_threat and not critical and follower is not None:
            return Decision(
                Action.IDLE,
                f"{danger}, but a follower is {follower.gap:.0f} m behind closing at "
                f"{follower.closing:.1f} m/s: hold speed rather than brake",
            )
        return Decision(Action.SLOWER, f"{danger}: slow down")

    if v < p.cruise_speed:
        faster = v + p.speed_step
        if leader is None:
            return Decision(Action.FASTER, "no vehicle ahead in my lane: speed up")
        # Speeding up now covers most of the step before the next decision: check the gaps
        # as if the ego already drove at the higher speed.
        reach = v + 0.6 * p.speed_step
        shifted = tuple(
            Other(
                gap=o.gap - (reach - faster) * p.period,
                speed=o.speed,
                closing=faster - o.speed,
                ttc=o.gap / (faster - o.speed) if faster - o.speed > 1e-6 else INF,
            )
            for o in here.ahead
        )
        problem = _front_problem(shifted, faster, p.safe_headway, p)
        if faster - leader.speed > p.max_closing:
            problem = f"would close in on the leader at {faster - leader.speed:.0f} m/s"
        if not problem:
            return Decision(
                Action.FASTER,
                f"leader {leader.gap:.0f} m ahead at {leader.speed:.0f} m/s leaves room to "
                f"drive {faster:.0f} m/s: speed up",
            )
        return Decision(
            Action.IDLE,
            f"leader {leader.gap:.0f} m ahead at {leader.speed:.0f} m/s: keep the distance",
        )
    return Decision(Action.IDLE, f"cruising at {v:.0f} m/s with a safe gap: keep speed")
