"""The highway's lateral *corridors*: the vehicles ahead of and behind the ego in a band of road.

``Scene.lanes`` only knows each vehicle's lane index. A corridor is the band the ego body sweeps
(now, or during a lane change) widened by
:data:`~oracle_service.domain.scene.CORRIDOR_HALF_WIDTH` either side, and a vehicle is in it when
its own band, now or within :data:`~oracle_service.domain.scene.LATERAL_LOOKAHEAD`, meets it: a
vehicle straddling two lanes or already moving into the ego's lane counts as being in it. The
careful driver (:mod:`~oracle_service.domain.heuristic.highway`) and the safety analysis
(:mod:`~oracle_service.domain.heuristic.safety`) read the road through the same corridors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from oracle_service.contract.schemas import LANE_WIDTH
from oracle_service.domain.heuristic.decision import INF
from oracle_service.domain.scene import (
    CORRIDOR_HALF_WIDTH,
    LATERAL_LOOKAHEAD,
    SETTLED_LATERAL_SPEED,
    SETTLED_OFFSET,
    VEHICLE_LENGTH,
    Scene,
    Vehicle,
)

_new = tuple.__new__  # NamedTuple construction without its Python-level __new__ (see scene.py)


class Other(NamedTuple):
    """A vehicle ahead of or behind the ego in a corridor."""

    gap: float  # [m] bumper to bumper
    speed: float  # [m/s] its own speed
    closing: float  # [m/s] rate at which the gap shrinks
    ttc: float  # [s]


@dataclass(frozen=True, slots=True)
class Corridor:
    ahead: tuple[Other, ...]  # every vehicle ahead in the band, nearest first
    follower: Other | None  # the nearest vehicle behind

    @property
    def leader(self) -> Other | None:
        return self.ahead[0] if self.ahead else None


def other(v: Vehicle, ahead: bool) -> Other:
    """``v`` as seen from the ego: its gap, speed, closing rate and time to collision."""
    gap = abs(v.dx) - VEHICLE_LENGTH
    closing = -v.dvx if ahead else v.dvx
    ttc = max(gap, 0.0) / closing if closing > 1e-6 else INF
    return _new(Other, (gap, v.speed, closing, ttc))


def lateral_span(v: Vehicle, ego_y: float, ego_vy: float, lookahead: float) -> tuple[float, float]:
    """[m] the lowest and highest absolute lateral position of ``v``'s centre, now and after
    ``lookahead`` [s] (``ego_y`` [m], ``ego_vy`` [m/s]: the ego's lateral position and speed)."""
    y0 = ego_y + v.dy
    y1 = y0 + (ego_vy + v.dvy) * lookahead
    return (y0, y1) if y0 <= y1 else (y1, y0)


def corridor(
    scene: Scene,
    low: float,
    high: float,
    half_width: float = CORRIDOR_HALF_WIDTH,
    lookahead: float = LATERAL_LOOKAHEAD,
) -> Corridor:
    """Vehicles whose lateral band (``half_width`` [m] either side of their centre), now or
    within ``lookahead`` [s], meets the absolute lateral band ``[low, high]`` [m]."""
    ego_y = scene.ego_position[1]
    ego_vy = scene.ego_speed * math.sin(scene.ego_heading)
    ahead: list[Vehicle] = []
    follower: Vehicle | None = None
    low, high = low - half_width, high + half_width
    for v in scene.vehicles:
        y0, y1 = lateral_span(v, ego_y, ego_vy, lookahead)
        if y1 < low or y0 > high:
            continue
        if v.dx >= 0.0:
            ahead.append(v)
        elif follower is None or v.dx > follower.dx:
            follower = v
    ahead.sort(key=lambda v: v.dx)
    return Corridor(
        ahead=tuple(other(v, ahead=True) for v in ahead),
        follower=other(follower, ahead=False) if follower else None,
    )


def own_band(
    scene: Scene,
    settled_offset: float = SETTLED_OFFSET,
    settled_lateral_speed: float = SETTLED_LATERAL_SPEED,
    lookahead: float = LATERAL_LOOKAHEAD,
) -> tuple[float, float, bool]:
    """The absolute lateral band ``(low, high)`` [m] the ego body sweeps over the next
    ``lookahead`` [s], and whether it is settled in its lane (nearer than ``settled_offset``
    [m] to the centre line and slower than ``settled_lateral_speed`` [m/s] sideways). While it
    is not, it is heading for a lane centre: the band reaches that lane's centre line."""
    ego_y = scene.ego_position[1]
    ego_vy = scene.ego_speed * math.sin(scene.ego_heading)
    centre = scene.ego_lane * LANE_WIDTH
    settled = abs(ego_y - centre) < settled_offset and abs(ego_vy) < settled_lateral_speed
    y_next = ego_y + ego_vy * lookahead
    if not settled:
        target_lane = min(max(round(y_next / LANE_WIDTH), 0), scene.lanes_count - 1)
        y_next = target_lane * LANE_WIDTH
    return min(ego_y, y_next), max(ego_y, y_next), settled
