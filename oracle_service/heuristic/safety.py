"""The safety analysis: which actions would lead to a collision within the next few seconds.

Every answer of the oracle names the actions this analysis finds **unsafe** in the state it was
asked about (``Recommendation.unsafe``), whichever link chose the action, so that a trainer's
shield can refuse them. It is not the careful driver's judgement (:mod:`.highway` avoids much
more than this: it keeps comfortable time gaps); an action is unsafe only when, executed now and
then held, it brings the ego's bumper within :attr:`SafetyLimits.min_gap` of another vehicle
while the others keep their speeds:

* the ego's speed follows the action's target speed as highway-env's speed controller does (a
  first-order lag of :attr:`SafetyLimits.speed_lag`), so its travel over a time ``t`` is known in
  closed form, and so is the smallest gap to a vehicle at constant speed over a horizon;
* **IDLE**, **FASTER**, **SLOWER** (target speed ``v``, ``v + step``, ``v - step``): the vehicles
  ahead in the ego's corridor (:mod:`.corridor`) over :attr:`~SafetyLimits.horizon`, and its
  follower over :attr:`~SafetyLimits.rear_horizon` (shorter: a follower brakes for the ego);
* **LANE_LEFT**, **LANE_RIGHT**: the target lane's vehicles ahead and its follower, now and over
  the same horizons, and the current leader while the ego body is still in its lane
  (:attr:`~SafetyLimits.lane_change_time`). A lane change off the road is ignored by
  highway-env (the ego keeps its lane and speed): it is judged as IDLE;
* the **roundabout** (:func:`_roundabout_gaps`): before the ring, the ego's arrival at its
  entry at the action's speed is timed against the outer lane's ring traffic
  (:func:`~oracle_service.heuristic.roundabout.ring_arrivals`, as the careful driver yields, with
  hard windows); every other vehicle by the clearance at its closest approach (constant
  velocities: bumper to bumper along the ego's heading, side to side across it). A lane change
  is one only on the ring (else it is judged as IDLE), and not with somebody alongside in the
  target lane.

``unsafe_actions`` never names all five actions: when every one is unsafe the least risky (the
largest of the smallest gaps) is left out, so that a shield always has an action to take. Like
the careful driver it is a pure function of the :class:`~oracle_service.scene.Scene` (``math``
only) and takes a few microseconds: it runs for every item of every answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from oracle_service.heuristic.corridor import Other, lateral_span, other, own_band
from oracle_service.heuristic.decision import INF
from oracle_service.heuristic.roundabout import (
    ROUNDABOUT,
    RoundaboutParams,
    approaching,
    entry_distance,
    ring_arrivals,
)
from oracle_service.scene import (
    CORRIDOR_HALF_WIDTH,
    LATERAL_LOOKAHEAD,
    VEHICLE_LENGTH,
    Scene,
    Vehicle,
    closest_approach,
)
from oracle_service.schemas import ACTION_NAMES, LANE_WIDTH, Action, ActionName


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """Hard limits of the safety analysis (not the careful driver's comfort margins)."""

    min_gap: float = 1.0  # [m] a predicted bumper-to-bumper gap below this is a collision
    horizon: float = 2.5  # [s] look-ahead to the vehicles ahead: the action is held this long
    rear_horizon: float = 1.5  # [s] look-ahead to a follower, which brakes for the ego after it
    lane_change_time: float = 1.0  # [s] the ego body is still in its lane this long after
    # starting a lane change: the current leader must leave room that long
    speed_step: float = 3.4  # [m/s] target-speed change of one FASTER / SLOWER on the highway
    speed_lag: float = 0.6  # [s] time constant of highway-env's speed control (TAU_ACC)
    # Roundabout.
    ring_speed_step: float = 8.0  # [m/s] target-speed change on the roundabout (0, 8, 16 m/s)
    ring_min_gap: float = 0.5  # [m] clearance (bumper to bumper or side to side) at the
    # closest approach below which two vehicles touch
    ring_side_gap: float = 2.0  # [m] bumper gap to a vehicle in the target ring lane
    merge_before: float = 0.75  # [s] a ring vehicle passing the ego's entry this long before
    merge_after: float = 0.75  # [s] ... or this long after the ego arrives there is run into


LIMITS = SafetyLimits()
VEHICLE_WIDTH = 2.0  # [m] highway-env's Vehicle.WIDTH
_LEFT, _IDLE, _RIGHT, _FASTER, _SLOWER = (int(a) for a in Action)


def unsafe_actions(
    scene: Scene, limits: SafetyLimits = LIMITS, roundabout: RoundaboutParams = ROUNDABOUT
) -> list[ActionName]:
    """The names of the actions that are unsafe in ``scene``, in action-index order; never all
    five (the one with the largest smallest gap is left out)."""
    if scene.env == "roundabout":
        gaps, limit = _roundabout_gaps(scene, limits, roundabout), limits.ring_min_gap
    else:
        gaps, limit = highway_gaps(scene, limits), limits.min_gap
    unsafe = [i for i, gap in enumerate(gaps) if gap < limit]
    if len(unsafe) == len(gaps):
        unsafe.remove(max(unsafe, key=lambda i: gaps[i]))
    return [ACTION_NAMES[i] for i in unsafe]


def highway_gaps(scene: Scene, limits: SafetyLimits = LIMITS) -> list[float]:
    """[m] for every action (by index), the smallest bumper gap it leads to on the highway.

    One pass over the vehicles: those that cannot come within ``min_gap`` during the horizon
    whatever the ego does (most of them) are dropped before their lateral band is looked at;
    the others are sorted into the ego's corridor and the two target lanes' corridors."""
    v = scene.ego_speed
    lag, horizon, rear = limits.speed_lag, limits.horizon, limits.rear_horizon
    fast, slow = v + limits.speed_step, max(v - limits.speed_step, 0.0)
    targets = ((_IDLE, v), (_FASTER, fast), (_SLOWER, slow))
    ego_y = scene.ego_position[1]
    ego_vy = v * math.sin(scene.ego_heading)
    low, high, _ = own_band(scene)
    reach = CORRIDOR_HALF_WIDTH
    low, high = low - reach, high + reach
    sides = [
        (action, lane * LANE_WIDTH - reach, lane * LANE_WIDTH + reach)
        for action, lane in ((_LEFT, scene.ego_lane - 1), (_RIGHT, scene.ego_lane + 1))
        if 0 <= lane < scene.lanes_count
    ]
    gaps = [INF] * len(Action)
    out_of_reach = VEHICLE_LENGTH + limits.min_gap  # [m] |dx| of a harmless vehicle, unless
    # it closes in on the ego
    for vehicle in scene.vehicles:
        dx, speed = vehicle.dx, vehicle.speed
        # The fastest it could close in: on the ego speeding up ahead, braking behind.
        if dx >= 0.0:
            ahead, closing, t = True, fast - speed, horizon
        else:
            ahead, closing, t = False, speed - slow, rear
        if abs(dx) - out_of_reach >= (closing * t if closing > 0.0 else 0.0):
            continue  # out of reach whatever the ego does
        y0, y1 = lateral_span(vehicle, ego_y, ego_vy, LATERAL_LOOKAHEAD)
        o = other(vehicle, ahead)
        if y1 >= low and y0 <= high:  # in the ego's corridor
            for action, target in targets:
                gaps[action] = min(gaps[action], _future_gap(o, ahead, v, target, t, lag))
            if ahead and sides:  # a lane change leaves it once the ego body is out of the lane
                escape = _future_gap(o, True, v, v, limits.lane_change_time, lag)
                for action, _, _ in sides:
                    gaps[action] = min(gaps[action], escape)
        for action, side_low, side_high in sides:
            if y1 >= side_low and y0 <= side_high:  # in the target lane's corridor
                gaps[action] = min(gaps[action], o.gap, _future_gap(o, ahead, v, v, t, lag))
    if len(sides) < 2:
        changes = {_LEFT, _RIGHT} - {side[0] for side in sides}
        for action in changes:
            gaps[action] = gaps[_IDLE]  # off the road: highway-env keeps the lane, an IDLE
    return gaps


def _travel(v: float, target: float, t: float, lag: float) -> float:
    """[m] the ego's travel over ``t`` [s] while its speed goes from ``v`` towards ``target``
    (first-order lag ``lag`` [s], as highway-env's speed controller)."""
    return target * t + (v - target) * lag * (1.0 - math.exp(-t / lag))


def _future_gap(
    o: Other, ahead: bool, v: float, target: float, horizon: float, lag: float
) -> float:
    """[m] the smallest gap to ``o`` (at constant speed) over ``(0, horizon]`` while the ego's
    speed goes from ``v`` towards ``target``. The gap is convex in time when the ego's speed
    moves away from ``o``'s side (braking behind a leader, speeding up before a follower); its
    minimum is then where the two speeds are equal, if that is within the horizon. Otherwise it
    is at the horizon (the gap now is not a future collision)."""
    w = o.speed
    sign = 1.0 if ahead else -1.0
    t = horizon
    if sign * (v - target) > 0.0:  # convex: an interior minimum where the speeds meet
        ratio = (w - target) / (v - target)
        if math.exp(-horizon / lag) < ratio < 1.0:
            t = -lag * math.log(ratio)
    return o.gap + sign * (w * t - _travel(v, target, t, lag))


def _clearance(o: Vehicle, change: float, horizon: float) -> float:
    """[m] how far apart the ego and ``o`` pass (at constant velocities, the ego's speed
    changed by ``change`` [m/s]): at their closest approach within ``horizon`` [s], the larger of
    the bumper gap along the ego's heading and the side gap across it (negative: they touch)."""
    dvx = o.dvx - change
    t, _ = closest_approach(o.dx, o.dy, dvx, o.dvy, horizon)
    return max(abs(o.dx + dvx * t) - VEHICLE_LENGTH, abs(o.dy + o.dvy * t) - VEHICLE_WIDTH)


def _roundabout_gaps(scene: Scene, limits: SafetyLimits, p: RoundaboutParams) -> list[float]:
    """[m] for every action (by index), the smallest clearance it leads to on the roundabout
    (0 for a merge into a ring vehicle's path)."""
    v = scene.ego_speed
    horizon, lag = limits.horizon, limits.speed_lag
    before = approaching(scene, p)
    # Before the ring, ring traffic is timed at the entry (its straight-line approach is not
    # its path); everything else by its closest approach at constant velocities.
    arrivals = ring_arrivals(scene, p) if before else []
    on_ring = {a.vehicle.row for a in arrivals}
    # The ego merges into the outer lane: the inner lane's traffic is one lane away.
    middle = (p.ring_inner + p.ring_outer) / 2.0
    outer = [a.eta for a in arrivals if a.radius > middle]
    distance = entry_distance(scene, p)
    gaps = [INF] * len(Action)
    for action, target in (
        (_IDLE, v),
        (_FASTER, v + limits.ring_speed_step),
        (_SLOWER, max(v - limits.ring_speed_step, 0.0)),
    ):
        # The ego's mean speed change over the horizon, behind the speed controller's lag.
        change = (target - v) * (1.0 - lag / horizon * (1.0 - math.exp(-horizon / lag)))
        gap = INF
        for o in scene.vehicles:
            if o.row not in on_ring:
                gap = min(gap, _clearance(o, change, horizon))
        if outer:
            # Its travel is target * t + (v - target) * lag once the lag has passed.
            ahead = distance - (v - target) * lag
            arrival = ahead / target if target > 0.0 else (0.0 if ahead <= 0.0 else INF)
            if arrival <= horizon and any(
                arrival - limits.merge_before <= eta <= arrival + limits.merge_after
                for eta in outer
            ):
                gap = min(gap, 0.0)  # it enters the ring in front of (or into) ring traffic
        gaps[action] = gap
    for action, step in ((_LEFT, -1), (_RIGHT, 1)):
        lane = scene.ego_lane + step
        if before or not 0 <= lane < scene.lanes_count:
            gaps[action] = gaps[_IDLE]  # no lane to change to: highway-env keeps the lane
            continue
        gap = gaps[_IDLE]
        for o in scene.vehicles:
            if o.lane == lane and abs(o.dx) - VEHICLE_LENGTH < limits.ring_side_gap:
                gap = min(gap, 0.0)  # somebody alongside in the target lane
        gaps[action] = gap
    return gaps
