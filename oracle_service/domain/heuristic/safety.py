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
  (:func:`~oracle_service.domain.heuristic.roundabout.ring_arrivals`, as the careful driver yields,
  with hard windows); every other vehicle by the clearance at its closest approach (constant
  velocities: bumper to bumper along the ego's heading, side to side across it). A lane change
  is one only on the ring (else it is judged as IDLE), and not with somebody alongside in the
  target lane.

``unsafe_actions`` never names all five actions: when every one is unsafe the least risky (the
largest of the smallest gaps) is left out, so that a shield always has an action to take. Like
the careful driver it is a pure function of the :class:`~oracle_service.domain.scene.Scene`
(``math`` only) and takes a few microseconds: it runs for every item of every answer. A batch whose
scenes no link built (the surrogate's answers) is analysed at once from its observations' rows
by :mod:`.safety_arrays` (numpy), to the same gaps and names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from oracle_service.contract.schemas import ACTION_NAMES, LANE_WIDTH, Action, ActionName
from oracle_service.domain.heuristic.corridor import own_band
from oracle_service.domain.heuristic.decision import INF
from oracle_service.domain.heuristic.roundabout import (
    ROUNDABOUT,
    RoundaboutParams,
    approaching,
    entry_distance,
    ring_arrivals,
)
from oracle_service.domain.scene import (
    CORRIDOR_HALF_WIDTH,
    LATERAL_LOOKAHEAD,
    VEHICLE_LENGTH,
    Scene,
    Vehicle,
    closest_approach,
)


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
_ACTIONS = len(Action)


def unsafe_actions(
    scene: Scene, limits: SafetyLimits = LIMITS, roundabout: RoundaboutParams = ROUNDABOUT
) -> list[ActionName]:
    """The names of the actions that are unsafe in ``scene``, in action-index order; never all
    five (the one with the largest smallest gap is left out)."""
    if scene.env == "roundabout":
        gaps, limit = _roundabout_gaps(scene, limits, roundabout), limits.ring_min_gap
    else:
        gaps, limit = highway_gaps(scene, limits), limits.min_gap
    unsafe: list[ActionName] = []
    for action in range(_ACTIONS):
        if gaps[action] < limit:
            unsafe.append(ACTION_NAMES[action])
    if len(unsafe) == _ACTIONS:
        del unsafe[gaps.index(max(gaps))]  # the least risky (the first of equals) is left out
    return unsafe


def highway_gaps(scene: Scene, limits: SafetyLimits = LIMITS) -> list[float]:
    """[m] for every action (by index), the smallest bumper gap it leads to on the highway.

    One pass over the vehicles: those that cannot come within ``min_gap`` during the horizon
    whatever the ego does (most of them) are dropped on their ``dx`` and speed alone; the others
    are sorted into the ego's corridor and the two target lanes' corridors (the bands of
    :mod:`.corridor`).

    It runs for every answer, a cached one included, where its code is cold in the CPU's caches
    and costs twice what it does in a loop of its own: so it reads no more of a vehicle than it
    needs, builds nothing per vehicle, and keeps its running minima with comparisons (the
    builtin ``min`` parses its arguments on every call)."""
    v = scene.ego_speed
    lag, horizon, rear = limits.speed_lag, limits.horizon, limits.rear_horizon
    fast = v + limits.speed_step
    slow = v - limits.speed_step
    if slow < 0.0:
        slow = 0.0
    ego_y = scene.ego_position[1]
    ego_vy = v * math.sin(scene.ego_heading)
    low, high, _ = own_band(scene)
    reach = CORRIDOR_HALF_WIDTH
    low, high = low - reach, high + reach
    # The target lanes' corridors, as (action, low, high); a lane change off the road is none.
    lane = scene.ego_lane
    left = (_LEFT, (lane - 1) * LANE_WIDTH - reach, (lane - 1) * LANE_WIDTH + reach)
    right = (_RIGHT, (lane + 1) * LANE_WIDTH - reach, (lane + 1) * LANE_WIDTH + reach)
    if lane == 0:
        sides: tuple[tuple[int, float, float], ...] = (right,) if scene.lanes_count > 1 else ()
    else:
        sides = (left, right) if lane + 1 < scene.lanes_count else (left,)
    gaps = [INF] * _ACTIONS
    out_of_reach = VEHICLE_LENGTH + limits.min_gap  # [m] |dx| of a harmless vehicle, unless
    # it closes in on the ego
    # [m] Nothing further ahead can be reached: it would have to close in faster than the ego at
    # its fastest (the metre keeps this quick test clear of the exact one's rounding).
    beyond = out_of_reach + fast * horizon + 1.0
    for vehicle in scene.vehicles:
        dx = vehicle.dx
        if dx >= beyond:
            continue
        speed = vehicle.speed
        # Out of reach whatever the ego does, when even the fastest it could close in (the ego
        # speeding up ahead, braking behind) leaves it out_of_reach away.
        if dx >= 0.0:
            room, closing, t, ahead = dx - out_of_reach, fast - speed, horizon, True
        else:
            room, closing, t, ahead = -dx - out_of_reach, speed - slow, rear, False
        if room >= (closing * t if closing > 0.0 else 0.0):
            continue
        # Its lateral span now and after LATERAL_LOOKAHEAD (corridor.lateral_span), and its
        # bumper gap (corridor.other).
        y0 = ego_y + vehicle.dy
        y1 = y0 + (ego_vy + vehicle.dvy) * LATERAL_LOOKAHEAD
        if y1 < y0:
            y0, y1 = y1, y0
        gap = (dx if ahead else -dx) - VEHICLE_LENGTH
        if y1 >= low and y0 <= high:  # in the ego's corridor
            for action, target in ((_IDLE, v), (_FASTER, fast), (_SLOWER, slow)):
                future = _future_gap(gap, speed, ahead, v, target, t, lag)
                if future < gaps[action]:
                    gaps[action] = future
            if ahead and sides:  # a lane change leaves it once the ego body is out of the lane
                escape = _future_gap(gap, speed, True, v, v, limits.lane_change_time, lag)
                for action, _, _ in sides:
                    if escape < gaps[action]:
                        gaps[action] = escape
        for action, side_low, side_high in sides:
            if y1 >= side_low and y0 <= side_high:  # in the target lane's corridor
                future = _future_gap(gap, speed, ahead, v, v, t, lag)
                if gap < gaps[action]:
                    gaps[action] = gap
                if future < gaps[action]:
                    gaps[action] = future
    # Off the road highway-env keeps the lane: a lane change there is an IDLE.
    if lane == 0:
        gaps[_LEFT] = gaps[_IDLE]
    if lane + 1 >= scene.lanes_count:
        gaps[_RIGHT] = gaps[_IDLE]
    return gaps


def _future_gap(
    gap: float, w: float, ahead: bool, v: float, target: float, horizon: float, lag: float
) -> float:
    """[m] the smallest gap to a vehicle ``gap`` [m] ahead of (or behind) the ego now, at the
    constant speed ``w`` [m/s], over ``(0, horizon]`` while the ego's speed goes from ``v``
    towards ``target``. The gap is convex in time when the ego's speed moves away from the
    other's side (braking behind a leader, speeding up before a follower); its minimum is then
    where the two speeds are equal, if that is within the horizon. Otherwise it is at the
    horizon (the gap now is not a future collision)."""
    sign = 1.0 if ahead else -1.0
    t = horizon
    if sign * (v - target) > 0.0:  # convex: an interior minimum where the speeds meet
        ratio = (w - target) / (v - target)
        if math.exp(-horizon / lag) < ratio < 1.0:
            t = -lag * math.log(ratio)
    # The ego's travel over t: its speed goes from v towards target behind a first-order lag
    # of lag [s], as highway-env's speed controller moves it.
    travel = target * t + (v - target) * lag * (1.0 - math.exp(-t / lag))
    return gap + sign * (w * t - travel)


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
    gaps = [INF] * _ACTIONS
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
