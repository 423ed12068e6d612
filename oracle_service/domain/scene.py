"""Observation → Scene: what a driver sees, in the terms the prompt and the heuristic use.

A :class:`Scene` holds the ego vehicle's lane and speed and, for every lane of the road, the
nearest vehicle ahead (the *leader*) and behind (the *follower*) with the bumper-to-bumper gap,
the relative speed, the time headway and the time to collision. It also keeps every observed
vehicle with its closest point of approach, which the roundabout logic needs.

Geometry. On the highway the road runs along +x, so longitudinal offsets are ``dx`` and lanes
come from ``y`` (lane *i* is centred on ``y = 4 i``; lane 0 is the leftmost). On the roundabout
the observation carries absolute ring positions whose lanes cannot be read off ``y``, so the
lanes are given with the request and offsets are projected on the ego's heading.

Vehicles and gaps are named tuples: immutable, and a tenth of the construction cost
of frozen dataclasses, which matters at up to 14 vehicles per request.

Conventions: distances in metres, speeds in m/s, times in seconds; ``math.inf`` where a time
does not apply (nobody closing in, nobody there).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

from oracle_service.contract.schemas import LANE_WIDTH, Observation, lane_of_y

VEHICLE_LENGTH = 5.0  # [m] highway-env's Vehicle.LENGTH; gaps are measured bumper to bumper
CPA_HORIZON = 5.0  # [s] look-ahead for the closest point of approach
# The lateral corridor of a lane: a vehicle counts as in it when its band, swept now or within
# the lookahead, meets the lane's (so a car cutting in counts in the lane it is entering). One
# definition for the heuristic's rules and the surrogate's scene features.
CORRIDOR_HALF_WIDTH = 2.4  # [m] half of two vehicle widths (1 + 1) plus a margin
LATERAL_LOOKAHEAD = 1.0  # [s] how far lateral motion is extrapolated
LANE_HORIZON = 5.0  # [s] horizon over which a lane's free gap ahead counts as speed
# When the highway ego counts as settled in its lane rather than in the middle of a lane change:
# nearer than this to the lane's centre line and slower than this sideways. One definition for
# the heuristic's rules and the highway prompt's text.
SETTLED_OFFSET = 0.8  # [m]
SETTLED_LATERAL_SPEED = 1.0  # [m/s]
INF = math.inf
# Built with tuple.__new__ directly: a NamedTuple's own __new__ is a Python function whose call
# was a tenth of a batch request's time here.
_new = tuple.__new__


class Vehicle(NamedTuple):
    """Another road user, relative to the ego vehicle."""

    row: int  # row of the observation it came from
    lane: int
    dx: float  # [m] longitudinal offset, + ahead of the ego
    dy: float  # [m] lateral offset, + towards higher lane indices (to the right)
    dvx: float  # [m/s] longitudinal speed minus the ego's
    dvy: float  # [m/s] lateral speed minus the ego's
    speed: float  # [m/s] its own speed

    @property
    def distance(self) -> float:
        """[m] current centre-to-centre distance."""
        return math.hypot(self.dx, self.dy)

    @property
    def cpa_time(self) -> float:
        """[s] time of closest approach in [0, CPA_HORIZON] at constant velocities."""
        return closest_approach(self.dx, self.dy, self.dvx, self.dvy)[0]

    @property
    def cpa_distance(self) -> float:
        """[m] centre distance at the closest approach."""
        return closest_approach(self.dx, self.dy, self.dvx, self.dvy)[1]


class Gap(NamedTuple):
    """The nearest vehicle ahead of or behind the ego in one lane."""

    row: int
    gap: float  # [m] bumper-to-bumper, negative when overlapping
    relative_speed: float  # [m/s] its speed minus the ego's (+: leader pulls away / follower gains)
    time_headway: float  # [s] gap over the speed of whoever is behind; inf at standstill
    ttc: float  # [s] time to collision at constant speeds; inf when not closing


class LaneView(NamedTuple):
    """One lane as the ego sees it."""

    index: int  # type: ignore[assignment]
    leader: Gap | None
    follower: Gap | None
    ahead: int  # number of observed vehicles ahead in this lane
    behind: int


@dataclass(frozen=True, slots=True)
class Scene:
    env: str
    lanes_count: int
    ego_lane: int
    ego_speed: float  # [m/s]
    ego_heading: float  # [rad] 0 along +x
    ego_position: tuple[float, float]  # [m] absolute
    last_action: str | None
    lanes: tuple[LaneView, ...]  # one per lane index, 0..lanes_count-1
    vehicles: tuple[Vehicle, ...] = field(default=())

    @property
    def current(self) -> LaneView:
        return self.lanes[self.ego_lane]

    @property
    def left(self) -> LaneView | None:
        """The lane LANE_LEFT would move to, or None at the left edge."""
        return self.lanes[self.ego_lane - 1] if self.ego_lane > 0 else None

    @property
    def right(self) -> LaneView | None:
        """The lane LANE_RIGHT would move to, or None at the right edge."""
        return self.lanes[self.ego_lane + 1] if self.ego_lane + 1 < self.lanes_count else None

    def lane(self, index: int) -> LaneView | None:
        return self.lanes[index] if 0 <= index < self.lanes_count else None


def lane_change_target(scene: Scene) -> int | None:
    """The highway lane the ego is moving into while it is not settled in its own (off the
    centre line by :data:`SETTLED_OFFSET` or more, or sideways at :data:`SETTLED_LATERAL_SPEED`
    or more): the lane nearest to where its lateral motion takes it within
    :data:`LATERAL_LOOKAHEAD`, which is ``scene.ego_lane`` while it completes a change. None
    when it is settled."""
    y = scene.ego_position[1]
    vy = scene.ego_speed * math.sin(scene.ego_heading)  # [m/s]
    if abs(y - scene.ego_lane * LANE_WIDTH) < SETTLED_OFFSET and abs(vy) < SETTLED_LATERAL_SPEED:
        return None
    target = round((y + vy * LATERAL_LOOKAHEAD) / LANE_WIDTH)
    return min(max(target, 0), scene.lanes_count - 1)


def _gap(vehicle: Vehicle, ego_speed: float, ahead: bool) -> Gap:
    gap = abs(vehicle.dx) - VEHICLE_LENGTH
    behind_speed = ego_speed if ahead else vehicle.speed
    closing = -vehicle.dvx if ahead else vehicle.dvx
    headway = gap / behind_speed if behind_speed > 1e-6 else INF
    ttc = max(gap, 0.0) / closing if closing > 1e-6 else INF
    return _new(Gap, (vehicle.row, gap, vehicle.dvx, max(headway, 0.0), ttc))


def closest_approach(
    dx: float, dy: float, dvx: float, dvy: float, horizon: float = CPA_HORIZON
) -> tuple[float, float]:
    """The time [s] in ``[0, horizon]`` and the centre distance [m] of the closest approach of
    a vehicle at relative position ``(dx, dy)`` [m] and velocity ``(dvx, dvy)`` [m/s], both at
    constant velocities."""
    speed2 = dvx * dvx + dvy * dvy
    t = 0.0 if speed2 < 1e-9 else -(dx * dvx + dy * dvy) / speed2
    t = min(max(t, 0.0), horizon)
    return t, math.hypot(dx + dvx * t, dy + dvy * t)


def analyse(obs: Observation) -> Scene:
    """Build the :class:`Scene` of a validated observation."""
    rows: Sequence[Sequence[float]] = obs.kinematics
    lanes_count = obs.road_lanes
    _, ego_x, ego_y, ego_vx, ego_vy = rows[0]
    ego_speed = math.hypot(ego_vx, ego_vy)
    if ego_speed > 0.1:
        ego_heading = math.atan2(ego_vy, ego_vx)
    elif obs.env == "roundabout":
        # Standing still (yielding before the entry, as a careful driver does): face the
        # roundabout's centre, the origin of its coordinates, which is where the entry leads.
        ego_heading = math.atan2(-ego_y, -ego_x) if math.hypot(ego_x, ego_y) > 1e-6 else 0.0
    else:
        ego_heading = 0.0  # along the highway
    given = obs.vehicle_lanes
    highway = obs.env == "highway"

    if given is not None:
        ego_lane = given[0]
    elif obs.ego_lane is not None:
        ego_lane = obs.ego_lane
    else:
        ego_lane = lane_of_y(ego_y)
    ego_lane = min(max(ego_lane, 0), lanes_count - 1)

    # On the highway offsets stay along the road axis, not the ego's momentary heading.
    cos_h, sin_h = math.cos(ego_heading), math.sin(ego_heading)

    vehicles: list[Vehicle] = []
    for i in range(1, len(rows)):
        presence, x, y, vx, vy = rows[i]
        if presence != 1.0:
            continue
        if given is not None and given[i] >= 0:
            lane = given[i]
        else:
            lane = min(max(lane_of_y(ego_y + y), 0), lanes_count - 1)
        speed = math.hypot(ego_vx + vx, ego_vy + vy)
        if highway:
            vehicles.append(_new(Vehicle, (i, lane, x, y, vx, vy, speed)))
        else:  # rotate the relative state into the ego frame
            vehicles.append(
                _new(
                    Vehicle,
                    (
                        i,
                        lane,
                        x * cos_h + y * sin_h,
                        -x * sin_h + y * cos_h,
                        vx * cos_h + vy * sin_h,
                        -vx * sin_h + vy * cos_h,
                        speed,
                    ),
                )
            )

    # One pass: the nearest vehicle ahead and behind in every lane, and the counts.
    leaders: list[Vehicle | None] = [None] * lanes_count
    followers: list[Vehicle | None] = [None] * lanes_count
    ahead = [0] * lanes_count
    behind = [0] * lanes_count
    for v in vehicles:
        lane = v.lane
        if v.dx >= 0.0:
            ahead[lane] += 1
            best = leaders[lane]
            if best is None or v.dx < best.dx:
                leaders[lane] = v
        else:
            behind[lane] += 1
            best = followers[lane]
            if best is None or v.dx > best.dx:
                followers[lane] = v
    views = []
    for lane in range(lanes_count):
        leader, follower = leaders[lane], followers[lane]
        views.append(
            _new(
                LaneView,
                (
                    lane,
                    _gap(leader, ego_speed, ahead=True) if leader else None,
                    _gap(follower, ego_speed, ahead=False) if follower else None,
                    ahead[lane],
                    behind[lane],
                ),
            )
        )

    return Scene(
        env=obs.env,
        lanes_count=lanes_count,
        ego_lane=ego_lane,
        ego_speed=ego_speed,
        ego_heading=ego_heading,
        ego_position=(ego_x, ego_y),
        last_action=obs.last_action,
        lanes=tuple(views),
        vehicles=tuple(vehicles),
    )
