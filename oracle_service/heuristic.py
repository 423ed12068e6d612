"""A rule-based careful driver: the answer of last resort when no LLM or surrogate can answer.

It follows the thesis prompt's rules and nothing else:

* keep a safe distance to the car ahead (time headway and time to collision);
* change lanes rarely, only when the current lane is blocked by a slower leader, the target lane
  is clearly better, and both its leader and follower gaps are safe ("double-check the target
  lane"); no new lane change right after one, except to escape a danger ahead;
* safety first, but drive efficiently: speed up when the road ahead allows it;
* on the roundabout, check traffic and slow down (down to a stop) when merging into a conflict.

The agent decides once per second and FASTER / SLOWER only move its target speed by one step, so
every rule looks one decision period ahead: it asks what the gaps will be when the next decision
comes, not what they are now. On a highway-env road the ego also cannot brake harder than about
one speed step per second, so "slow down" has to start early.

Gaps are recomputed here from ``scene.vehicles`` over a lateral *corridor* (the band the ego body
sweeps now or during a lane change), so that a vehicle straddling two lanes or already moving
into the ego's lane counts as being in it; ``Scene.lanes`` only knows each vehicle's lane index.

``decide`` is a pure function of the :class:`~oracle_service.scene.Scene` (``math`` only; no
numpy) and takes a few microseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from oracle_service.scene import VEHICLE_LENGTH, Scene, Vehicle
from oracle_service.schemas import LANE_WIDTH, Action

INF = math.inf
LANE_CHANGES = ("LANE_LEFT", "LANE_RIGHT")


@dataclass(frozen=True, slots=True)
class Decision:
    """The heuristic's answer: an action and a short sentence saying why."""

    action: Action
    reason: str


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
    lane_horizon: float = 5.0  # [s] horizon over which a lane's free gap counts as speed
    lc_front_headway: float = 1.2  # [s] time gap to the new leader right after the change
    lc_rear_headway: float = 1.0  # [s] new follower's time gap to the ego after the change
    lc_min_ttc: float = 6.0  # [s] to the new leader and from the new follower
    follower_brake: float = 2.0  # [m/s²] braking a lane change may impose on the new follower
    escape_gap: float = 0.5  # [m] gap to the current leader that must remain while moving out
    escape_time: float = 0.6  # [s] time the ego needs to move its body out of the lane
    settled_offset: float = 0.8  # [m] off the lane centre the ego counts as mid lane change
    settled_lateral_speed: float = 1.0  # [m/s] lateral speed above which it is mid change
    # Lateral geometry.
    corridor_half_width: float = 2.4  # [m] half vehicle widths (1 + 1) plus a margin
    lateral_lookahead: float = 1.0  # [s] how far lateral motion is extrapolated


@dataclass(frozen=True, slots=True)
class RoundaboutParams:
    """Thresholds of the roundabout rules (highway-env's ring: centre (0, 0), radii 20 and 24 m)."""

    centre: tuple[float, float] = (0.0, 0.0)  # [m] ring centre, absolute
    ring_inner: float = 20.0  # [m] radius of the inner lane's centre line
    ring_outer: float = 24.0  # [m] radius of the outer lane's centre line
    ring_margin: float = 3.0  # [m] beyond the lane centre lines a vehicle counts as on the ring
    cruise_speed: float = 15.0  # [m/s] no FASTER at or above this (top target speed is 16)
    merge_window: float = 2.5  # [s] a ring vehicle passing the entry this close to the ego's
    # arrival (before or after) is a conflict
    merge_behind: float = 1.0  # [s] a ring vehicle that passed the entry this recently still is
    entry_speed: float = 8.0  # [m/s] the ego's assumed speed to the entry when it speeds up
    conflict_distance: float = 7.0  # [m] closest approach that counts as a conflict on the ring
    conflict_horizon: float = 3.0  # [s] only conflicts this soon count
    min_headway: float = 1.5  # [s] to a vehicle ahead in the ego's path
    min_gap: float = 6.0  # [m]
    path_half_width: float = 3.0  # [m] lateral band counted as the ego's path
    standstill_speed: float = 0.5  # [m/s] below this the ego's heading is unknown


HIGHWAY = HighwayParams()
ROUNDABOUT = RoundaboutParams()


def decide(
    scene: Scene, highway: HighwayParams = HIGHWAY, roundabout: RoundaboutParams = ROUNDABOUT
) -> Decision:
    """The careful driver's action for ``scene``, with its reason."""
    if scene.env == "roundabout":
        return _roundabout(scene, roundabout)
    return _highway(scene, highway)


# --- highway -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Other:
    """A vehicle ahead of or behind the ego in a corridor."""

    gap: float  # [m] bumper to bumper
    speed: float  # [m/s] its own speed
    closing: float  # [m/s] rate at which the gap shrinks
    ttc: float  # [s]


@dataclass(frozen=True, slots=True)
class _Corridor:
    ahead: tuple[_Other, ...]  # every vehicle ahead in the band, nearest first
    follower: _Other | None  # the nearest vehicle behind

    @property
    def leader(self) -> _Other | None:
        return self.ahead[0] if self.ahead else None


def _other(v: Vehicle, ahead: bool) -> _Other:
    gap = abs(v.dx) - VEHICLE_LENGTH
    closing = -v.dvx if ahead else v.dvx
    ttc = max(gap, 0.0) / closing if closing > 1e-6 else INF
    return _Other(gap=gap, speed=v.speed, closing=closing, ttc=ttc)


def _corridor(scene: Scene, low: float, high: float, p: HighwayParams) -> _Corridor:
    """Vehicles whose lateral band, now or within the lookahead, meets ``[low, high]``."""
    ego_y = scene.ego_position[1]
    ego_vy = scene.ego_speed * math.sin(scene.ego_heading)
    ahead: list[Vehicle] = []
    follower: Vehicle | None = None
    reach = p.corridor_half_width
    for v in scene.vehicles:
        y0 = ego_y + v.dy
        y1 = y0 + (ego_vy + v.dvy) * p.lateral_lookahead
        if max(y0, y1) < low - reach or min(y0, y1) > high + reach:
            continue
        if v.dx >= 0.0:
            ahead.append(v)
        elif follower is None or v.dx > follower.dx:
            follower = v
    ahead.sort(key=lambda v: v.dx)
    return _Corridor(
        ahead=tuple(_other(v, ahead=True) for v in ahead),
        follower=_other(follower, ahead=False) if follower else None,
    )


def _brake_distance(speed: float, other_speed: float, p: HighwayParams) -> float:
    """[m] distance lost while braking from ``speed`` down to ``other_speed``."""
    excess = max(speed - other_speed, 0.0)
    return excess * excess / (2.0 * p.brake)


def _front_problem(
    ahead: tuple[_Other, ...], speed: float, headway: float, p: HighwayParams
) -> str:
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


def _lane_speed(corridor: _Corridor, speed: float, p: HighwayParams) -> float:
    """[m/s] the speed the ego can expect to hold in a lane over the next few seconds."""
    expected = p.cruise_speed
    for other in corridor.ahead:
        slack = other.gap - (p.min_gap + speed * p.safe_headway)
        expected = min(expected, other.speed + max(slack, 0.0) / p.lane_horizon)
    return expected


def _lane_change_problem(corridor: _Corridor, speed: float, p: HighwayParams) -> str:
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


def _highway(scene: Scene, p: HighwayParams) -> Decision:
    v = scene.ego_speed
    ego_y = scene.ego_position[1]
    ego_vy = v * math.sin(scene.ego_heading)
    lane = scene.ego_lane
    centre = lane * LANE_WIDTH
    settled = abs(ego_y - centre) < p.settled_offset and abs(ego_vy) < p.settled_lateral_speed
    just_changed = scene.last_action in LANE_CHANGES

    # The band the ego body sweeps over the next period (it is heading for a lane centre).
    y_next = ego_y + ego_vy * p.lateral_lookahead
    if not settled:
        target_lane = min(max(round(y_next / LANE_WIDTH), 0), scene.lanes_count - 1)
        y_next = target_lane * LANE_WIDTH
    here = _corridor(scene, min(ego_y, y_next), max(ego_y, y_next), p)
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
            _Other(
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


# --- roundabout --------------------------------------------------------------------------------


def _absolute(scene: Scene, other: Vehicle) -> tuple[float, float, float, float]:
    """Absolute position and velocity of ``other`` (its offsets are in the ego's frame)."""
    cos_h, sin_h = math.cos(scene.ego_heading), math.sin(scene.ego_heading)
    ex, ey = scene.ego_position
    evx, evy = scene.ego_speed * cos_h, scene.ego_speed * sin_h
    x = ex + other.dx * cos_h - other.dy * sin_h
    y = ey + other.dx * sin_h + other.dy * cos_h
    vx = evx + other.dvx * cos_h - other.dvy * sin_h
    vy = evy + other.dvx * sin_h + other.dvy * cos_h
    return x, y, vx, vy


def _merge_conflict(scene: Scene, p: RoundaboutParams) -> str:
    """Before entering the ring: a ring vehicle reaching the ego's entry point near its arrival."""
    cx, cy = p.centre
    ex, ey = scene.ego_position[0] - cx, scene.ego_position[1] - cy
    radius = math.hypot(ex, ey)
    distance = max(radius - p.ring_outer, 0.0)
    arrival = distance / max(scene.ego_speed, p.entry_speed)
    entry_angle = math.atan2(ey, ex)
    for other in scene.vehicles:
        x, y, vx, vy = _absolute(scene, other)
        x, y = x - cx, y - cy
        r = math.hypot(x, y)
        if not p.ring_inner - p.ring_margin <= r <= p.ring_outer + p.ring_margin:
            continue
        omega = (x * vy - y * vx) / (r * r)  # [rad/s] its angular speed around the centre
        if abs(omega) < 1e-3:
            continue
        # Angle still to go to the ego's entry point, in its direction of travel.
        to_go = (entry_angle - math.atan2(y, x)) * (1.0 if omega > 0 else -1.0)
        to_go = (to_go + math.pi) % (2.0 * math.pi) - math.pi
        eta = to_go / abs(omega)
        if -p.merge_behind <= eta <= arrival + p.merge_window:
            return (
                f"vehicle on the ring reaches my entry in {max(eta, 0.0):.1f} s, "
                f"I arrive in {arrival:.1f} s"
            )
    return ""


def _roundabout(scene: Scene, p: RoundaboutParams) -> Decision:
    v = scene.ego_speed
    cx, cy = p.centre
    radius = math.hypot(scene.ego_position[0] - cx, scene.ego_position[1] - cy)
    approaching = radius > p.ring_outer + p.ring_margin
    if approaching:
        # Moving towards the centre: the ego has not merged yet.
        heading_x, heading_y = math.cos(scene.ego_heading), math.sin(scene.ego_heading)
        inward = (scene.ego_position[0] - cx) * heading_x + (scene.ego_position[1] - cy) * heading_y
        # At a standstill the scene's heading is 0 (it comes from the velocity): a stopped ego
        # outside the ring is waiting to merge.
        approaching = inward < 0.0 or v < p.standstill_speed
    if approaching:
        why = _merge_conflict(scene, p)
        if why:
            return Decision(Action.SLOWER, f"{why}: yield and slow down before merging")

    conflict: Vehicle | None = None
    leader: Vehicle | None = None
    for other in scene.vehicles:
        if other.dx <= 0.0:
            continue
        if other.cpa_distance < p.conflict_distance and other.cpa_time < p.conflict_horizon:
            if conflict is None or other.cpa_time < conflict.cpa_time:
                conflict = other
        if abs(other.dy) < p.path_half_width and (leader is None or other.dx < leader.dx):
            leader = other
    if conflict is not None:
        return Decision(
            Action.SLOWER,
            f"vehicle {conflict.distance:.0f} m away comes within {conflict.cpa_distance:.0f} m "
            f"in {conflict.cpa_time:.1f} s: yield and slow down",
        )
    if leader is not None:
        gap = leader.dx - VEHICLE_LENGTH
        if gap < p.min_gap + v * p.min_headway:
            return Decision(
                Action.SLOWER, f"vehicle {gap:.0f} m ahead in my path: keep the distance"
            )
    if v < p.cruise_speed:
        return Decision(Action.FASTER, "no conflicting traffic: speed up")
    return Decision(Action.IDLE, "no conflicting traffic: keep speed")
