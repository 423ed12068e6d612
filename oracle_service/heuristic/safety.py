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
* the **roundabout** (:func:`_roundabout_gaps`): the closest approach to every vehicle at the
  action's speed, and a lane change only on the ring, to a target lane with nobody alongside.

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
from oracle_service.heuristic.roundabout import ROUNDABOUT, RoundaboutParams
from oracle_service.scene import (
    CORRIDOR_HALF_WIDTH,
    LATERAL_LOOKAHEAD,
    VEHICLE_LENGTH,
    Scene,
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
    ring_horizon: float = 2.0  # [s] look-ahead of the closest approach
    ring_min_distance: float = 4.0  # [m] centre-to-centre distance below which two vehicles
    # touch (5 m long, 2 m wide: ~3.5 m end to side, plus a margin)
    ring_side_gap: float = 2.0  # [m] bumper gap to a vehicle in the target ring lane


LIMITS = SafetyLimits()
_LEFT, _IDLE, _RIGHT, _FASTER, _SLOWER = (int(a) for a in Action)


def unsafe_actions(
    scene: Scene, limits: SafetyLimits = LIMITS, roundabout: RoundaboutParams = ROUNDABOUT
) -> list[ActionName]:
    """The names of the actions that are unsafe in ``scene``, in action-index order; never all
    five (the one with the largest smallest gap is left out)."""
    if scene.env == "roundabout":
        gaps, limit = _roundabout_gaps(scene, limits, roundabout), limits.ring_min_distance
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


def _roundabout_gaps(scene: Scene, limits: SafetyLimits, p: RoundaboutParams) -> list[float]:
    """[m] for every action (by index), the smallest centre distance it leads to on the ring."""
    v = scene.ego_speed
    horizon = limits.ring_horizon
    gaps = [INF] * len(Action)
    for action, target in (
        (Action.IDLE, v),
        (Action.FASTER, v + limits.ring_speed_step),
        (Action.SLOWER, max(v - limits.ring_speed_step, 0.0)),
    ):
        # The ego's mean speed change over the horizon, behind the speed controller's lag.
        lag = limits.speed_lag
        change = (target - v) * (1.0 - lag / horizon * (1.0 - math.exp(-horizon / lag)))
        gap = INF
        for o in scene.vehicles:
            gap = min(gap, closest_approach(o.dx, o.dy, o.dvx - change, o.dvy, horizon)[1])
        gaps[action] = gap
    cx, cy = p.centre
    radius = math.hypot(scene.ego_position[0] - cx, scene.ego_position[1] - cy)
    on_ring = p.ring_inner - p.ring_margin <= radius <= p.ring_outer + p.ring_margin
    for action, step in ((Action.LANE_LEFT, -1), (Action.LANE_RIGHT, 1)):
        lane = scene.ego_lane + step
        if not on_ring or not 0 <= lane < scene.lanes_count:
            gaps[action] = gaps[Action.IDLE]  # no lane to change to: highway-env keeps the lane
            continue
        gap = gaps[Action.IDLE]
        for o in scene.vehicles:
            if o.lane == lane and abs(o.dx) - VEHICLE_LENGTH < limits.ring_side_gap:
                gap = 0.0  # somebody alongside in the target lane
        gaps[action] = gap
    return gaps
