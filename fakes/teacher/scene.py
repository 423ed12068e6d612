"""The scene a prompt describes, as the teacher reads it: typed, in the text's own numbers.

:class:`HighwayScene` and :class:`RoundaboutScene` hold what the prompt's user text shows
(:mod:`fakes.teacher.parse` builds them), nothing more. Units: distances in metres, speeds in
m/s, times in seconds; ``math.inf`` stands for "not closing" (TTC) and "n/a (standing still)"
(time gap); a TTC printed as "over 30 s" reads as :data:`TTC_OVER`, the lower bound the text
gives.

The teacher is a testing tool and imports nothing of the project (``tests/fakes/test_fakes.py``):
the action names are its own, and a test keeps them equal to the wire contract's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

ACTION_NAMES = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")  # the wire contract's
TTC_OVER = 30.0  # [s] what "time to collision over 30 s" / "TTC over 30 s" reads as
INF = math.inf

Variant = Literal["full", "no_verification", "minimal"]


@dataclass(frozen=True, slots=True)
class Neighbour:
    """The closest vehicle ahead of or behind the ego in one highway lane, as the text shows it."""

    count: int  # vehicles on this side of the ego in the lane
    gap: float  # [m] bumper to bumper; negative: alongside, overlapping by that much
    relative_speed: float  # [m/s] its speed minus the ego's
    time_gap: float  # [s] gap over the speed of whoever is behind; inf at standstill
    ttc: float  # [s] time to collision; inf when not closing, TTC_OVER for "over 30 s"
    from_lane: int | None = None  # the lane of a vehicle reaching in from another one


@dataclass(frozen=True, slots=True)
class HighwayLane:
    index: int
    ahead: Neighbour | None
    behind: Neighbour | None
    # A vehicle of another lane reaching into this one (over the line or moving across it),
    # shown when it is nearer than the lane's own closest on that side; its count is 1.
    ahead_in: Neighbour | None = None
    behind_in: Neighbour | None = None


@dataclass(frozen=True, slots=True)
class RingNeighbour:
    """The closest vehicle ahead of or behind the ego in one roundabout lane."""

    count: int  # vehicles on this side of the ego in the lane
    distance: float  # [m] between vehicle centres
    closing: float | None  # [m/s] speed at which it closes in, 0.0 when the text says none;
    # None in the minimal variant, which never says


@dataclass(frozen=True, slots=True)
class RingLane:
    index: int
    ahead: RingNeighbour | None
    behind: RingNeighbour | None


@dataclass(frozen=True, slots=True)
class HighwayScene:
    variant: Variant
    lanes_count: int
    ego_lane: int  # 0 is the leftmost lane
    ego_speed: float  # [m/s]
    has_left: bool  # the text says a lane lies on the ego's left (LANE_LEFT possible)
    has_right: bool
    lanes: tuple[HighwayLane, ...]  # one per lane, in index order
    last_action: str | None  # None: the first decision
    # The lane the ego is moving into while a lane change is under way (its own lane while it
    # completes one); None when the text says none is (it is settled in its lane).
    lane_change: int | None = None
    env: Literal["highway"] = "highway"

    @property
    def current(self) -> HighwayLane:
        return self.lanes[self.ego_lane]


@dataclass(frozen=True, slots=True)
class RoundaboutScene:
    variant: Variant
    lanes_count: int
    ego_lane: int  # 0 is the inner lane
    ego_speed: float  # [m/s]
    lanes: tuple[RingLane, ...]
    last_action: str | None
    env: Literal["roundabout"] = "roundabout"

    @property
    def current(self) -> RingLane:
        return self.lanes[self.ego_lane]


Scene = HighwayScene | RoundaboutScene
