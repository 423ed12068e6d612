"""The careful driver on the roundabout: yield to ring traffic before merging, keep the distance.

highway-env's ring is centred on (0, 0) with lane radii 20 and 24 m; the observation carries
absolute positions, so ring traffic is found by its radius and its angular speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from oracle_service.contract.schemas import Action
from oracle_service.domain.heuristic.decision import Decision
from oracle_service.domain.scene import VEHICLE_LENGTH, Scene, Vehicle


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


ROUNDABOUT = RoundaboutParams()


def absolute(scene: Scene, other: Vehicle) -> tuple[float, float, float, float]:
    """Absolute position and velocity of ``other`` (its offsets are in the ego's frame)."""
    cos_h, sin_h = math.cos(scene.ego_heading), math.sin(scene.ego_heading)
    ex, ey = scene.ego_position
    evx, evy = scene.ego_speed * cos_h, scene.ego_speed * sin_h
    x = ex + other.dx * cos_h - other.dy * sin_h
    y = ey + other.dx * sin_h + other.dy * cos_h
    vx = evx + other.dvx * cos_h - other.dvy * sin_h
    vy = evy + other.dvx * sin_h + other.dvy * cos_h
    return x, y, vx, vy


class RingArrival(NamedTuple):
    """A vehicle moving around the ring, and when it reaches the ego's entry point."""

    vehicle: Vehicle
    radius: float  # [m] its distance from the ring's centre
    eta: float  # [s] until it reaches the ego's entry point; negative: passed it that long ago


def ring_arrivals(scene: Scene, p: RoundaboutParams) -> list[RingArrival]:
    """Every vehicle on the ring that moves around it, with the time [s] it takes to reach the
    ego's entry point (where the ego's radius meets the ring) in its direction of travel
    (within half a turn either way)."""
    cx, cy = p.centre
    ex, ey = scene.ego_position[0] - cx, scene.ego_position[1] - cy
    entry_angle = math.atan2(ey, ex)
    arrivals = []
    for other in scene.vehicles:
        x, y, vx, vy = absolute(scene, other)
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
        arrivals.append(RingArrival(other, r, to_go / abs(omega)))
    return arrivals


def entry_distance(scene: Scene, p: RoundaboutParams) -> float:
    """[m] from the ego to the ring's outer lane (0 on or inside it)."""
    cx, cy = p.centre
    return max(
        math.hypot(scene.ego_position[0] - cx, scene.ego_position[1] - cy) - p.ring_outer, 0.0
    )


def approaching(scene: Scene, p: RoundaboutParams) -> bool:
    """Whether the ego has not merged yet: outside the ring and moving towards its centre (or
    standing, waiting to merge: at a standstill the scene's heading comes from the velocity)."""
    cx, cy = p.centre
    radius = math.hypot(scene.ego_position[0] - cx, scene.ego_position[1] - cy)
    if radius <= p.ring_outer + p.ring_margin:
        return False
    heading_x, heading_y = math.cos(scene.ego_heading), math.sin(scene.ego_heading)
    inward = (scene.ego_position[0] - cx) * heading_x + (scene.ego_position[1] - cy) * heading_y
    return inward < 0.0 or scene.ego_speed < p.standstill_speed


def _merge_conflict(scene: Scene, p: RoundaboutParams) -> str:
    """Before entering the ring: a ring vehicle reaching the ego's entry point near its arrival."""
    arrival = entry_distance(scene, p) / max(scene.ego_speed, p.entry_speed)
    for _, _, eta in ring_arrivals(scene, p):
        if -p.merge_behind <= eta <= arrival + p.merge_window:
            return (
                f"vehicle on the ring reaches my entry in {max(eta, 0.0):.1f} s, "
                f"I arrive in {arrival:.1f} s"
            )
    return ""


def decide(scene: Scene, p: RoundaboutParams = ROUNDABOUT) -> Decision:
    """The careful driver's action on a roundabout ``scene``, with its reason."""
    v = scene.ego_speed
    if approaching(scene, p):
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
