"""The safety analysis of :mod:`.safety` over a batch of highway observations at once (numpy).

:func:`~oracle_service.domain.heuristic.safety.unsafe_actions` reads a
:class:`~oracle_service.domain.scene.Scene`, and analysing an observation into one costs several
times what a surrogate's answer does. A link that answers without reading the scene (the surrogate,
whose features come from the observation) leaves the batch's ``unsafe`` fields to
:func:`highway_unsafe`, which reads the observations' rows as one ``(batch, rows, 5)`` array
and gives the same names, item for item, as ``unsafe_actions(analyse(observation))``:

* every step of :func:`~oracle_service.domain.heuristic.safety.highway_gaps` is done on arrays, with
  the same floating-point operations in the same order, so that every gap is the same number;
* what numpy would round differently from Python's :mod:`math` (``hypot``, ``atan2``, ``sin``,
  ``exp``, ``log`` differ in the last bit for some arguments) is computed with :mod:`math`:
  the ego's speed and heading once an item, a vehicle's speed only where it moves sideways
  (else it is exactly ``|vx|``), and the time of an interior closest gap only for the few
  vehicles that have one. Every other exponential is one of three constants.

The roundabout is not done here: no link that answers it skips the scene
(:func:`~oracle_service.domain.heuristic.safety.unsafe_actions` stays its analysis).
Imported only where numpy is (the surrogate's libraries), and so a module of the links, not of
the heuristic package, which imports no numpy: the service starts without it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from oracle_service.contract.schemas import (
    ACTION_NAMES,
    LANE_WIDTH,
    Action,
    ActionName,
    Observation,
)
from oracle_service.domain.heuristic.safety import LIMITS, SafetyLimits
from oracle_service.domain.scene import (
    CORRIDOR_HALF_WIDTH,
    LATERAL_LOOKAHEAD,
    SETTLED_LATERAL_SPEED,
    SETTLED_OFFSET,
    VEHICLE_LENGTH,
)
from oracle_service.domain.stacked import Stacked

if TYPE_CHECKING:
    from numpy.typing import NDArray

_LEFT, _IDLE, _RIGHT, _FASTER, _SLOWER = (int(a) for a in Action)
_ACTIONS = len(Action)
_BITS = np.array([1 << a for a in range(_ACTIONS)], dtype=np.int64)
#: The names of every set of actions, by its bit mask (bit ``a``: action ``a`` is unsafe).
_NAMES: tuple[tuple[ActionName, ...], ...] = tuple(
    tuple(ACTION_NAMES[a] for a in range(_ACTIONS) if mask >> a & 1) for mask in range(32)
)
UNSAFE_NAMES = _NAMES  #: the names of a mask of :func:`unsafe_masks`


def highway_unsafe(
    observations: Sequence[Observation],
    rows: NDArray[Any] | None = None,
    limits: SafetyLimits = LIMITS,
) -> list[list[ActionName]]:
    """``unsafe_actions(analyse(o))`` for every highway observation ``o``, at once. ``rows``:
    their kinematics stacked as ``features.Batch`` stacks them ([N, 15, 5], zeros past an
    observation's rows), when the caller has them already."""
    if not observations:
        return []
    return stacked_unsafe(Stacked.of(observations, rows), limits)


def stacked_unsafe(stack: Stacked, limits: SafetyLimits = LIMITS) -> list[list[ActionName]]:
    """:func:`highway_unsafe` of a stacked batch, from its arrays alone (no observation of it
    is built)."""
    names = _NAMES
    return [list(names[mask]) for mask in unsafe_masks(stack, limits).tolist()]


def unsafe_masks(stack: Stacked, limits: SafetyLimits = LIMITS) -> NDArray[np.int64]:
    """:func:`stacked_unsafe` as one bit mask an item ([N] int64; bit ``a``: action ``a`` is
    unsafe), whose names are ``UNSAFE_NAMES[mask]``."""
    if not len(stack):
        return np.zeros(0, dtype=np.int64)
    rows = stack.rows
    gaps = _gaps(_ego(stack), rows, limits)
    unsafe = gaps < limits.min_gap
    every = np.flatnonzero(unsafe.all(axis=1))
    if len(every):  # the least risky (the first of equals) is left out
        unsafe[every, np.argmax(gaps[every], axis=1)] = False
    masks: NDArray[np.int64] = unsafe @ _BITS
    return masks


class Ego(NamedTuple):
    """Per item, what :func:`~oracle_service.domain.scene.analyse` says of the ego, as arrays."""

    vx: NDArray[np.float64]  # [m/s] its row's vx and vy
    vy: NDArray[np.float64]
    speed: NDArray[np.float64]  # [m/s] Scene.ego_speed
    y: NDArray[np.float64]  # [m] Scene.ego_position[1]
    lateral: NDArray[np.float64]  # [m/s] ego_speed * sin(ego_heading)
    lane: NDArray[np.float64]  # Scene.ego_lane
    lanes: NDArray[np.float64]  # Scene.lanes_count
    low: NDArray[np.float64]  # [m] corridor.own_band
    high: NDArray[np.float64]


def _ego(stack: Stacked) -> Ego:
    other = next((env for env in stack.envs if env != "highway"), None)
    if other is not None:
        raise ValueError(f"highway_unsafe analyses highway observations only, not {other}")
    # Observation.road_lanes, and the ego's lane as the observation states it (-1: unstated).
    rows = stack.rows
    ego = rows[:, 0, :]
    y, vx, vy = ego[:, 2], ego[:, 3], ego[:, 4]
    # Straight along the road: the speed is vx and the heading 0, exactly as math has them.
    speed = np.abs(vx)
    lateral = np.zeros_like(vx)
    turned = np.flatnonzero((vy != 0.0) | ~(vx > 0.0))
    for k, x, z in zip(turned.tolist(), vx[turned].tolist(), vy[turned].tolist(), strict=True):
        speed[k] = v = math.hypot(x, z)
        lateral[k] = v * math.sin(math.atan2(z, x) if v > 0.1 else 0.0)
    count = stack.lanes_count.astype(np.float64)
    lane = stack.ego_lane.astype(np.float64)
    lane = np.where(lane < 0.0, np.floor(y / LANE_WIDTH + 0.5), lane)  # schemas.lane_of_y
    lane = np.minimum(np.maximum(lane, 0.0), count - 1.0)
    # corridor.own_band, on arrays.
    settled = (np.abs(y - lane * LANE_WIDTH) < SETTLED_OFFSET) & (
        np.abs(lateral) < SETTLED_LATERAL_SPEED
    )
    heading_to = y + lateral * LATERAL_LOOKAHEAD
    centre = np.minimum(np.maximum(np.rint(heading_to / LANE_WIDTH), 0.0), count - 1.0)
    heading_to = np.where(settled, heading_to, centre * LANE_WIDTH)
    low, high = np.minimum(y, heading_to), np.maximum(y, heading_to)
    return Ego(vx, vy, speed, y, lateral, lane, count, low, high)


class Near(NamedTuple):
    """The vehicles that are not out of reach whatever the ego does, as flat arrays."""

    item: NDArray[np.intp]  # the observation's index in the batch
    row: NDArray[np.intp]  # its row in the observation
    dx: NDArray[np.float64]
    dy: NDArray[np.float64]
    dvy: NDArray[np.float64]
    speed: NDArray[np.float64]  # its own speed (Vehicle.speed)
    ahead: NDArray[np.bool_]
    horizon: NDArray[np.float64]  # [s] the horizon or the rear horizon


def _near(ego: Ego, rows: NDArray[Any], limits: SafetyLimits) -> Near:
    fast = ego.speed + limits.speed_step
    slow = np.maximum(ego.speed - limits.speed_step, 0.0)
    out_of_reach = VEHICLE_LENGTH + limits.min_gap
    beyond = out_of_reach + fast * limits.horizon + 1.0
    present = rows[:, 1:, 0] == 1.0
    dx = rows[:, 1:, 1]
    i, j = np.nonzero(present & (dx < beyond[:, None]))
    other = rows[i, j + 1]
    dx, dy, dvy = other[:, 1], other[:, 2], other[:, 4]
    side_x = ego.vx[i] + other[:, 3]
    side_y = ego.vy[i] + dvy
    speed = np.abs(side_x)  # math.hypot(x, 0.0) is |x|
    moving = np.flatnonzero(side_y != 0.0)
    if len(moving):
        pairs = zip(side_x[moving].tolist(), side_y[moving].tolist(), strict=True)
        speed[moving] = [math.hypot(a, b) for a, b in pairs]
    ahead = dx >= 0.0
    room = np.where(ahead, dx - out_of_reach, -dx - out_of_reach)
    closing = np.where(ahead, fast[i] - speed, speed - slow[i])
    t = np.where(ahead, limits.horizon, limits.rear_horizon)
    keep = np.flatnonzero(room < np.where(closing > 0.0, closing * t, 0.0))
    return Near(
        i[keep], j[keep] + 1, dx[keep], dy[keep], dvy[keep], speed[keep], ahead[keep], t[keep]
    )


def _gaps(ego: Ego, rows: NDArray[Any], limits: SafetyLimits) -> NDArray[np.float64]:
    """``highway_gaps`` of every item: [N, 5], by action index."""
    lag = limits.speed_lag
    near = _near(ego, rows, limits)
    i, ahead, t, speed = near.item, near.ahead, near.horizon, near.speed
    v = ego.speed[i]
    fast = v + limits.speed_step
    slow = np.maximum(v - limits.speed_step, 0.0)
    reach = CORRIDOR_HALF_WIDTH
    left = ego.lane > 0.0  # a lane to change to on either side
    right = ego.lane + 1.0 < ego.lanes
    # Lateral spans (corridor.lateral_span) and bumper gaps (corridor.other).
    y0 = ego.y[i] + near.dy
    y1 = y0 + (ego.lateral[i] + near.dvy) * LATERAL_LOOKAHEAD
    y0, y1 = np.minimum(y0, y1), np.maximum(y0, y1)
    gap = np.where(ahead, near.dx, -near.dx) - VEHICLE_LENGTH
    e_t = np.where(ahead, math.exp(-limits.horizon / lag), math.exp(-limits.rear_horizon / lag))
    gaps = np.full((len(ego.speed), _ACTIONS), math.inf)

    def lowest(action: int, where: NDArray[np.bool_], values: NDArray[np.float64]) -> None:
        np.minimum.at(gaps[:, action], i[where], values[where])

    own = (y1 >= ego.low[i] - reach) & (y0 <= ego.high[i] + reach)
    held = _future_gaps(gap, speed, ahead, v, v, t, e_t, lag)  # IDLE, and in a target lane
    lowest(_IDLE, own, held)
    lowest(_FASTER, own, _future_gaps(gap, speed, ahead, v, fast, t, e_t, lag))
    lowest(_SLOWER, own, _future_gaps(gap, speed, ahead, v, slow, t, e_t, lag))
    # A lane change leaves a vehicle ahead in the own corridor once the ego body is out.
    leaving = own & ahead
    change = limits.lane_change_time
    escape = _future_gaps(
        gap[leaving], speed[leaving], ahead[leaving], v[leaving], v[leaving],
        np.full(int(leaving.sum()), change), np.full(int(leaving.sum()), math.exp(-change / lag)),
        lag,
    )  # fmt: skip
    beside = np.minimum(gap, held)
    for action, exists, step in ((_LEFT, left, -1.0), (_RIGHT, right, 1.0)):
        there = exists[i]
        np.minimum.at(gaps[:, action], i[leaving & there], escape[there[leaving]])
        centre = (ego.lane[i] + step) * LANE_WIDTH
        lowest(action, there & (y1 >= centre - reach) & (y0 <= centre + reach), beside)
    # Off the road highway-env keeps the lane: a lane change there is an IDLE.
    gaps[~left, _LEFT] = gaps[~left, _IDLE]
    gaps[~right, _RIGHT] = gaps[~right, _IDLE]
    return gaps


def _future_gaps(
    gap: NDArray[np.float64],
    w: NDArray[np.float64],
    ahead: NDArray[np.bool_],
    v: NDArray[np.float64],
    target: NDArray[np.float64],
    horizon: NDArray[np.float64],
    e_horizon: NDArray[np.float64],  # math.exp(-horizon / lag), element by element
    lag: float,
) -> NDArray[np.float64]:
    """``safety._future_gap`` element by element (``e_horizon``: its ``exp(-horizon / lag)``)."""
    sign = np.where(ahead, 1.0, -1.0)
    t = horizon.copy()
    e = e_horizon.copy()
    change = v - target
    convex = np.flatnonzero(sign * change > 0.0)  # an interior minimum where the speeds meet
    if len(convex):
        ratio = (w[convex] - target[convex]) / change[convex]
        inside = (e_horizon[convex] < ratio) & (ratio < 1.0)
        where = convex[inside]
        if len(where):
            times = [-lag * math.log(r) for r in ratio[inside].tolist()]
            t[where] = times
            e[where] = [math.exp(-x / lag) for x in times]
    travel = target * t + change * lag * (1.0 - e)
    return gap + sign * (w * t - travel)
