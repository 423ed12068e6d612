"""The teacher's highway rules, on the scene the prompt describes (:class:`HighwayScene`).

What a driver reading the prompt can do with it: per lane one vehicle ahead and one behind (the
nearer of the lane's own closest and a vehicle reaching in from another lane), with the gap and
relative speed as printed (1 m, 0.5 m/s), and whether the ego is still changing lanes. The
ego's path is its lane, and while it changes lanes also the lane it moves into. The rules, in
order:

1. **Change lanes** when the own lane is blocked (a slow leader: the speed the lane allows over
   the next seconds is well under the cruise speed; or the leader is too close), never while a
   lane change is still under way, not right after one unless the front is critical, and only
   into a neighbouring lane that is faster by ``lane_gain`` (any gain when critical) with a
   safe gap to its leader and to its follower. The faster of the two wins; the left one on a
   tie.
2. **Slow down** when the leader is too close to keep the speed one more decision period (time
   gap, time to collision, room to brake down to its speed), unless a close, faster follower
   makes braking the greater danger and the front is not critical: then hold the speed.
3. **Speed up** below the cruise speed when the leader leaves room at the higher speed.
4. Otherwise **keep the speed**.

Every check looks one decision period ahead: FASTER and SLOWER move the target speed by one
step, and the next decision comes ``period`` seconds later.
"""

from __future__ import annotations

from typing import NamedTuple

from fakes.teacher.profiles import HighwayRules
from fakes.teacher.scene import INF, HighwayLane, HighwayScene, Neighbour

LANE_CHANGES = ("LANE_LEFT", "LANE_RIGHT")


class Decision(NamedTuple):
    """The teacher's answer: an action name and the sentence it gives as its reasoning."""

    action: str
    reason: str


class _Ahead(NamedTuple):
    """A vehicle ahead as the rules weigh it."""

    gap: float  # [m]
    speed: float  # [m/s] its own speed
    ttc: float  # [s]


def _ahead(n: Neighbour, v: float) -> _Ahead:
    return _Ahead(n.gap, v + n.relative_speed, n.ttc)


def _nearest(*vehicles: Neighbour | None) -> Neighbour | None:
    """The nearest of a lane's vehicles on one side (its own closest, one reaching in)."""
    return min((n for n in vehicles if n is not None), key=lambda n: n.gap, default=None)


def _leader(lane: HighwayLane) -> Neighbour | None:
    return _nearest(lane.ahead, lane.ahead_in)


def _follower(lane: HighwayLane) -> Neighbour | None:
    return _nearest(lane.behind, lane.behind_in)


def _brake_room(v: float, other_speed: float, r: HighwayRules) -> float:
    """[m] distance given up while braking from ``v`` down to ``other_speed`` at ``r.brake``."""
    excess = max(v - other_speed, 0.0)
    return excess * excess / (2.0 * r.brake)


def _front_problem(ahead: list[_Ahead], v: float, headway: float, r: HighwayRules) -> str:
    """Why keeping ``v`` for one more period is unsafe, "" when it is safe.

    ``ahead`` is nearest first: the nearest must keep the time gap ``headway`` and a time to
    collision of ``min_ttc``; every one must leave room to brake down to its speed.
    """
    for k, other in enumerate(ahead):
        if k == 0 and other.ttc < r.min_ttc:
            return (
                f"the car ahead is {other.gap:.0f} m away with a time to collision of "
                f"{other.ttc:.1f} s"
            )
        after = other.gap - (v - other.speed) * r.period
        wanted = r.min_gap + _brake_room(v, other.speed, r) + (v * headway if k == 0 else 0.0)
        if after < wanted:
            return (
                f"the car {other.gap:.0f} m ahead drives {other.speed:.1f} m/s while I drive "
                f"{v:.1f} m/s (I want {wanted:.0f} m)"
            )
    return ""


def _lane_speed(ahead: list[_Ahead], v: float, r: HighwayRules) -> float:
    """[m/s] the speed a path lets the ego hold over the next ``lane_horizon`` seconds."""
    speed = r.cruise_speed
    for other in ahead:
        room = max(other.gap - (r.min_gap + v * r.safe_headway), 0.0)
        speed = min(speed, other.speed + room / r.lane_horizon)
    return speed


def _change_problem(lane: HighwayLane, v: float, r: HighwayRules) -> str:
    """Why moving into ``lane`` now is unsafe, "" when both its gaps are."""
    ahead = _leader(lane)
    leader = _ahead(ahead, v) if ahead is not None else None
    front = _front_problem([leader] if leader else [], v, r.lc_front_headway, r)
    if front:
        return front
    if leader is not None and leader.ttc < r.lc_min_ttc:
        return f"its car ahead is {leader.gap:.0f} m away (time to collision {leader.ttc:.1f} s)"
    follower = _follower(lane)
    if follower is not None:
        speed = v + follower.relative_speed
        excess = max(speed - v, 0.0)
        wanted = r.min_gap + speed * r.lc_rear_headway + excess * excess / (2 * r.follower_brake)
        if follower.gap < wanted or follower.ttc < r.lc_min_ttc:
            return f"its car behind is {follower.gap:.0f} m away (I want {wanted:.0f} m)"
    return ""


def _lane_change(
    scene: HighwayScene, v: float, own_speed: float, critical: bool, r: HighwayRules
) -> tuple[str, int, float] | None:
    """``(action, target lane, gain [m/s])`` of the best safe lane change, or None."""
    best: tuple[str, int, float] | None = None
    for action, step in (("LANE_LEFT", -1), ("LANE_RIGHT", 1)):
        target = scene.ego_lane + step
        if not 0 <= target < scene.lanes_count:
            continue
        lane = scene.lanes[target]
        ahead = _leader(lane)
        gain = _lane_speed([_ahead(ahead, v)] if ahead else [], v, r) - own_speed
        if gain < (0.0 if critical else r.lane_gain) or _change_problem(lane, v, r):
            continue
        if best is None or gain > best[2]:
            best = (action, target, gain)
    return best


def _path(scene: HighwayScene, v: float) -> tuple[list[_Ahead], Neighbour | None]:
    """The vehicles ahead in the ego's path, nearest first, and the nearest one behind.

    Settled, the path is the ego's lane; in the middle of a lane change it is both the ego's lane
    and the lane it moves into, its body sweeping across the two.
    """
    lanes = [scene.current]
    if scene.lane_change is not None and scene.lane_change != scene.ego_lane:
        lanes.append(scene.lanes[scene.lane_change])
    ahead = sorted((_ahead(n, v) for lane in lanes if (n := _leader(lane))), key=lambda a: a.gap)
    return ahead, _nearest(*(_follower(lane) for lane in lanes))


def decide(scene: HighwayScene, r: HighwayRules) -> Decision:
    """The action for a highway scene under the thresholds ``r``, with its reason."""
    v = scene.ego_speed
    ahead, follower = _path(scene, v)
    leader = ahead[0] if ahead else None

    danger = _front_problem(ahead, v, r.min_headway, r)
    critical = leader is not None and (
        leader.ttc < r.critical_ttc
        or leader.gap < r.min_gap
        or any(o.gap < _brake_room(v, o.speed, r) + r.escape_gap for o in ahead)
    )
    rear_threat = follower is not None and (
        follower.ttc < r.rear_min_ttc
        or (follower.gap < r.rear_min_gap and follower.relative_speed > 0)
    )

    own_speed = _lane_speed(ahead, v, r)
    blocked = bool(danger) or own_speed < r.cruise_speed - r.lane_gain / 2
    can_leave = leader is None or leader.gap - (v - leader.speed) * r.escape_time >= r.escape_gap
    just_changed = scene.last_action in LANE_CHANGES
    settled = scene.lane_change is None  # no new lane change before this one is done
    if settled and blocked and can_leave and (critical or not just_changed):
        change = _lane_change(scene, v, own_speed, critical, r)
        if change is not None:
            action, target, gain = change
            why = danger or f"my lane only allows about {own_speed:.0f} m/s"
            return Decision(
                action,
                f"{why}; Lane-{target} is about {gain:.0f} m/s faster with safe gaps ahead and "
                f"behind, so I change to it.",
            )

    if danger:
        if rear_threat and not critical and follower is not None:
            return Decision(
                "IDLE",
                f"{danger}, but the car behind is {follower.gap:.0f} m away and closing, so I "
                f"hold my speed rather than brake.",
            )
        return Decision("SLOWER", f"{danger}, so I slow down.")

    if v < r.cruise_speed:
        if leader is None:
            return Decision("FASTER", "my lane is free ahead, so I speed up.")
        faster = v + r.speed_step
        # Most of the step is covered before the next decision: check the gaps as if driving
        # at the higher speed already.
        shifted = [
            _Ahead(
                o.gap - (v + 0.6 * r.speed_step - faster) * r.period,
                o.speed,
                o.gap / (faster - o.speed) if faster - o.speed > 1e-6 else INF,
            )
            for o in ahead
        ]
        problem = _front_problem(shifted, faster, r.safe_headway, r)
        if not problem and faster - leader.speed <= r.max_closing:
            return Decision(
                "FASTER",
                f"the car ahead is {leader.gap:.0f} m away at {leader.speed:.1f} m/s, room to "
                f"drive {faster:.1f} m/s, so I speed up.",
            )
        return Decision(
            "IDLE",
            f"the car ahead is {leader.gap:.0f} m away at {leader.speed:.1f} m/s, so I keep my "
            f"distance.",
        )
    return Decision("IDLE", f"I cruise at {v:.1f} m/s with a safe gap, so I keep my speed.")
