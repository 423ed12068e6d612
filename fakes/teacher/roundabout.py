"""The teacher's roundabout rules, on the scene the prompt describes (:class:`RoundaboutScene`).

The roundabout prompt shows less than the highway's: per lane the vehicles ahead and behind and
the closest one's centre distance, and (not in the minimal variant) the speed at which it closes
in. The rules, in order:

1. **Yield**: slow down when the closest vehicle ahead in any lane is within
   ``conflict_distance`` or will be within ``conflict_horizon`` seconds at the speed it closes in
   (where the text does not say, at the ego's own speed: the careful reading).
2. **Keep the distance**: slow down when the bumper gap to the vehicle ahead in the ego's lane is
   under ``min_gap`` plus ``min_headway`` seconds at the ego's speed.
3. **Speed up** below the cruise speed, otherwise keep the speed. No lane changes: the ring is
   short and the prompt does not tell where the exit is.
"""

from __future__ import annotations

from fakes.teacher.highway import Decision
from fakes.teacher.profiles import RoundaboutRules
from fakes.teacher.scene import RingNeighbour, RoundaboutScene


def _conflict(ahead: RingNeighbour, v: float, r: RoundaboutRules) -> bool:
    closing = v if ahead.closing is None else ahead.closing
    if ahead.distance < r.conflict_distance:
        return True
    return closing > 0 and (ahead.distance - r.conflict_distance) / closing < r.conflict_horizon


def decide(scene: RoundaboutScene, r: RoundaboutRules) -> Decision:
    """The action for a roundabout scene under the thresholds ``r``, with its reason."""
    v = scene.ego_speed
    for lane in scene.lanes:
        ahead = lane.ahead
        if ahead is not None and _conflict(ahead, v, r):
            return Decision(
                "SLOWER",
                f"a vehicle in Lane-{lane.index} is {ahead.distance:.0f} m ahead and closing in, "
                f"so I yield and slow down.",
            )
    leader = scene.current.ahead
    if leader is not None:
        gap = leader.distance - r.vehicle_length
        if gap < r.min_gap + v * r.min_headway:
            return Decision(
                "SLOWER",
                f"the vehicle ahead in my lane is {gap:.0f} m away, so I keep my distance.",
            )
    if v < r.cruise_speed:
        return Decision("FASTER", "no conflicting traffic ahead, so I speed up.")
    return Decision("IDLE", "no conflicting traffic ahead, so I keep my speed.")
