"""The highway prompt: the thesis's Listings 1-3 ("Standard Highway Environment").

* Part 1, basic info and task description (Listing 1), is the static ``system`` text: the
  mature-driving-assistant sentence, the two highway rules, the five actions and how to read the
  numbers of the scene.
* Part 2, the scene description (Listing 2, whose body the report leaves out), is built from the
  :class:`~oracle_service.domain.scene.Scene`: the lanes that exist and which are left / right of
  the ego, the ego lane and speed, whether the ego is still in the middle of a lane change (and into
  which lane), then for every lane the vehicles ahead and behind with the closest one's gap,
  relative speed, time gap and time to collision, and a vehicle of another lane reaching into
  the lane (over the lane line or moving across it) where it is nearer than the lane's own
  closest on that side.
* Part 3, the safety verification (Listing 3), is the attention points, the last action and the
  answer format.

Deviations from the listings, on purpose:

* "You are Claude, a large language model." is left out: the same prompt goes to Claude, Phi-3
  and any OpenAI-compatible model. The assistant sentence is kept as it stands.
* "You have already driven for 0 seconds." is left out: the elapsed time is not part of the wire
  contract and would make every prompt unique, defeating the cache.
* Listing 1's "The decision made by the agent LAST time step was ..." is not repeated in the
  static part; Listing 3's "Your last action was '...'" (in the varying ``user`` part) says it.
"""

from __future__ import annotations

import math
from functools import lru_cache

from oracle_service.contract.schemas import ACTION_NAMES, LANE_WIDTH
from oracle_service.domain.prompts._format import signed_half, time_gap, ttc
from oracle_service.domain.scene import (
    CORRIDOR_HALF_WIDTH,
    LATERAL_LOOKAHEAD,
    VEHICLE_LENGTH,
    Gap,
    Scene,
    Vehicle,
    lane_change_target,
)

ACTIONS_TEXT = """Your available actions are:
- LANE_LEFT: change to the lane on your left
- IDLE: remain in the current lane at the current speed
- LANE_RIGHT: change to the lane on your right
- FASTER: accelerate the vehicle
- SLOWER: decelerate the vehicle"""

# Listing 1, without the Claude clause and the elapsed time (see the module docstring).
BASIC_INFO = """You are now acting as a mature driving assistant, who can give accurate and \
correct advice for human drivers in complex urban driving scenarios. The information in the \
current scenario:

- You, the 'ego' car, are now driving on a highway.

There are several rules you need to follow when you drive on a highway:

1. Try to keep a safe distance from the car in front of you.

2. DONT change lanes frequently. If you want to change lanes, double-check the safety of \
vehicles in the target lane."""

READING_GUIDE = """How to read the scenario: lanes are numbered from the left, Lane-0 being the \
leftmost lane, so LANE_LEFT moves to the lane with the next lower number and LANE_RIGHT to the \
next higher one. A gap is the bumper-to-bumper distance in metres. The relative speed is the \
other vehicle's speed minus yours, in m/s (negative: it is slower than you). The time gap is the \
gap divided by the speed of the vehicle behind, and the time to collision is the gap divided by \
the speed at which the two vehicles close in, both in seconds."""

SYSTEM_FULL = f"{BASIC_INFO}\n\n{ACTIONS_TEXT}\n\n{READING_GUIDE}"

SYSTEM_MINIMAL = """You are a driving assistant on a highway. Actions: LANE_LEFT, IDLE, \
LANE_RIGHT, FASTER, SLOWER. Lanes are numbered from the left (Lane-0 is the leftmost); LANE_LEFT \
lowers the lane number, LANE_RIGHT raises it. For the closest vehicle ahead and behind in each \
lane: bumper-to-bumper gap [m], its speed minus yours [m/s], time gap [s], time to collision \
(TTC) [s]."""

SYSTEM = {"full": SYSTEM_FULL, "no_verification": SYSTEM_FULL, "minimal": SYSTEM_MINIMAL}

# Listing 3, the attention points, verbatim.
ATTENTION_POINTS = """Attention points:
1. Safety is the main priority. You can stay IDLE or even go slower, but under no circumstances \
should you collide with the lead vehicle.
2. You are not supposed to change lanes frequently, only when necessary to keep the vehicle \
safe. Before changing lanes, check safety factors like safe distance and speed of other vehicles.
3. Safety is a priority, but do not forget efficiency.
4. You should only make a decision once you have verified safety with other vehicles. \
Otherwise, make a new decision and verify its safety from scratch.
5. Your suggested action has to be one from the five listed actions:
   - IDLE
   - SLOWER
   - FASTER
   - LANE_LEFT
   - LANE_RIGHT"""

ANSWER_FORMAT = "Final decision: <final decision>"

_LAST_ACTIONS: tuple[str | None, ...] = (None, *ACTION_NAMES)


def _last_sentence(last: str | None) -> str:
    if last is None:
        return "Your last action was none (this is the first decision)."
    return f"Your last action was '{last}'."


def _tail(variant: str, last: str | None) -> str:
    """The closing part: attention points (full only), the last action and the answer format."""
    if variant == "minimal":
        return f"Last action: {last or 'none (first decision)'}. Answer only as:\n{ANSWER_FORMAT}"
    closing = (
        f"{_last_sentence(last)} Please recommend an action for the current scenario only in "
        f"this format:\n{ANSWER_FORMAT}"
    )
    return f"{ATTENTION_POINTS}\n\n{closing}" if variant == "full" else closing


_TAILS = {(v, last): _tail(v, last) for v in SYSTEM for last in _LAST_ACTIONS}


def _relation(offset: int) -> str:
    if offset == 0:
        return "your lane"
    side = "left" if offset < 0 else "right"
    if abs(offset) == 1:
        return f"on your {side}"
    return f"{abs(offset)} lanes to your {side}"


@lru_cache(maxsize=256)
def _layout(lanes: int, ego: int) -> tuple[str, str, tuple[str, ...], str]:
    """The speed-independent text of a road layout, for the full and the minimal scene.

    Returns the full header before and after the ego speed (up to the left / right sentence),
    the per-lane headings and the minimal header after the speed (without its full stop).
    """
    names = [f"Lane-{i}" for i in range(lanes)]
    if lanes == 1:
        road = "The road has 1 lane: Lane-0."
    else:
        listed = ", ".join([f"{names[0]} (leftmost)", *names[1:-1], f"{names[-1]} (rightmost)"])
        road = f"The road has {lanes} lanes: {listed}."
    left = names[ego - 1] if ego > 0 else None
    right = names[ego + 1] if ego + 1 < lanes else None
    if left is None and right is None:
        sides = (
            "There is no lane on your left or on your right (the road has a single lane), so "
            "LANE_LEFT and LANE_RIGHT are not possible."
        )
    elif left is None:
        sides = (
            f"There is no lane on your left (you are in the leftmost lane), so LANE_LEFT is not "
            f"possible. {right} is on your right."
        )
    elif right is None:
        sides = (
            f"{left} is on your left. There is no lane on your right (you are in the rightmost "
            f"lane), so LANE_RIGHT is not possible."
        )
    else:
        sides = f"{left} is on your left and {right} is on your right."
    before = (
        f"Here is the current scenario:\n{road}\nEgo vehicle: you are in Lane-{ego}, driving at "
    )
    after = f" m/s.\n{sides}"
    headings = tuple(f"{names[i]} ({_relation(i - ego)}):" for i in range(lanes))
    minimal_after = (
        f" m/s; road Lane-0 (leftmost) to Lane-{lanes - 1} (rightmost); "
        f"left {left or 'none (no lane)'}; right {right or 'none (no lane)'}"
    )
    return before, after, headings, minimal_after


def _lane_change(scene: Scene, minimal: bool) -> str:
    """What the ego is doing sideways: "" when it is settled in its lane, else the lane it is
    moving into (its own while it completes a change; see ``scene.lane_change_target``).

    Without it a reader cannot tell an ego that has just started a lane change, or not yet
    finished one, from one driving on its lane's centre line, and would start another.
    """
    target = lane_change_target(scene)
    if target is None:
        return ""
    if target == scene.ego_lane:
        return (
            f"; completing a lane change into Lane-{target}"
            if minimal
            else f"\nYou are completing a lane change into Lane-{target}."
        )
    return (
        f"; changing lanes to Lane-{target}"
        if minimal
        else f"\nYou are changing lanes from Lane-{scene.ego_lane} to Lane-{target}."
    )


def _reaching_in(scene: Scene) -> dict[tuple[int, str], Vehicle]:
    """Per ``(lane, "ahead" | "behind")``: the nearest vehicle of another lane that reaches into
    the lane, when it is nearer than the lane's own closest on that side.

    A vehicle reaches into a lane when its lateral sweep, from where it is to where its lateral
    speed takes it within ``LATERAL_LOOKAHEAD``, comes within ``CORRIDOR_HALF_WIDTH`` of the
    lane's centre line: its body is over the lane line, or it is moving across it (the
    heuristic's corridor). Without it a reader cannot tell a car cutting in from one keeping to
    its lane.
    """
    ego_y = scene.ego_position[1]
    ego_vy = scene.ego_speed * math.sin(scene.ego_heading)
    top = scene.lanes_count - 1
    ceil, floor = math.ceil, math.floor
    nearest: dict[tuple[int, str], Vehicle] = {}
    for v in scene.vehicles:
        low = ego_y + v.dy
        high = low + (ego_vy + v.dvy) * LATERAL_LOOKAHEAD
        if high < low:
            low, high = high, low
        # The lanes whose centre line the sweep [low, high] comes within the half width of
        # (comparisons, not the builtins min and max: this runs for every vehicle of every
        # prompt, a cached answer's included).
        first = ceil((low - CORRIDOR_HALF_WIDTH) / LANE_WIDTH)
        if first < 0:
            first = 0
        last = floor((high + CORRIDOR_HALF_WIDTH) / LANE_WIDTH)
        if last > top:
            last = top
        home = v.lane
        if last < first or (first == home and last == home):
            continue  # most sweeps reach their own lane alone: nothing to look up
        side = "ahead" if v.dx >= 0.0 else "behind"
        for lane in range(first, last + 1):
            if lane == home:
                continue
            best = nearest.get((lane, side))
            if best is None or abs(v.dx) < abs(best.dx):
                nearest[(lane, side)] = v
    shown: dict[tuple[int, str], Vehicle] = {}
    for (lane, side), v in nearest.items():
        view = scene.lanes[lane]
        own = view.leader if side == "ahead" else view.follower
        if own is None or abs(v.dx) - VEHICLE_LENGTH < own.gap:
            shown[(lane, side)] = v
    return shown


def _numbers(gap: Gap, ahead: bool, ego_speed: float) -> tuple[int, float, float, float]:
    """The rounded gap and relative speed, and the time gap and TTC computed from them.

    The times follow :mod:`oracle_service.domain.scene`'s definitions but from the *rounded* gap and
    speeds, so the text is a function of the rounded numbers alone: a 0.1 m/s change of a
    2 m/s closing speed would otherwise move the TTC by 5 % and split the cache.
    """
    gap_m = round(gap.gap)
    relative = round(gap.relative_speed * 2) / 2
    behind_speed = ego_speed if ahead else ego_speed + relative
    closing = -relative if ahead else relative
    clear = max(gap_m, 0)
    headway = clear / behind_speed if behind_speed > 0.0 else math.inf
    collision = clear / closing if closing > 0.0 else math.inf
    return gap_m, relative, headway, collision


def _side(count: int, gap: Gap | None, where: str, ego_speed: float) -> str:
    if gap is None:
        return f"  {where}: none"
    gap_m, relative, headway, collision = _numbers(gap, where == "ahead", ego_speed)
    closest = (
        f"the closest is alongside you (overlapping by {-gap_m} m)"
        if gap_m < 0
        else f"the closest {gap_m} m {where}"
    )
    return (
        f"  {where}: {count} vehicle(s), {closest}, relative speed {signed_half(relative)} m/s, "
        f"time gap {time_gap(headway)}, {ttc(collision)}"
    )


def _intruder(v: Vehicle, where: str, ego_speed: float, short: bool) -> str:
    """A vehicle of another lane reaching into this one (see :func:`_reaching_in`)."""
    gap = Gap(v.row, abs(v.dx) - VEHICLE_LENGTH, v.dvx, 0.0, 0.0)  # only gap and speed are read
    gap_m, relative, headway, collision = _numbers(gap, where == "ahead", ego_speed)
    if short:
        return (
            f"{where} reaching in from Lane-{v.lane}: {gap_m} m, {signed_half(relative)} m/s, "
            f"time gap {time_gap(headway)}, {ttc(collision, short=True)}"
        )
    closest = f"alongside you (overlapping by {-gap_m} m)" if gap_m < 0 else f"{gap_m} m {where}"
    return (
        f"  {where}, reaching in from Lane-{v.lane}: {closest}, relative speed "
        f"{signed_half(relative)} m/s, time gap {time_gap(headway)}, {ttc(collision)}"
    )


def _side_short(count: int, gap: Gap | None, where: str, ego_speed: float) -> str:
    if gap is None:
        return f"{where} none"
    gap_m, relative, headway, collision = _numbers(gap, where == "ahead", ego_speed)
    return (
        f"{where} {count}, closest {gap_m} m, {signed_half(relative)} m/s, "
        f"time gap {time_gap(headway)}, {ttc(collision, short=True)}"
    )


def build_user(scene: Scene, variant: str) -> str:
    """The scene description and the closing part for ``variant`` (already validated)."""
    before, after, headings, minimal_after = _layout(scene.lanes_count, scene.ego_lane)
    tail = _TAILS.get((variant, scene.last_action)) or _tail(variant, scene.last_action)
    speed = round(scene.ego_speed * 2) / 2  # [m/s] as printed; the times derive from it
    cutting = _reaching_in(scene)
    if variant == "minimal":
        changing = _lane_change(scene, minimal=True)
        parts = [f"Ego: Lane-{scene.ego_lane}, {speed:.1f}{minimal_after}{changing}."]
        for view in scene.lanes:
            sides = []
            for where, count, gap in (("ahead", view.ahead, view.leader),
                                      ("behind", view.behind, view.follower)):  # fmt: skip
                sides.append(_side_short(count, gap, where, speed))
                if (view.index, where) in cutting:
                    sides.append(_intruder(cutting[(view.index, where)], where, speed, True))
            parts.append(f"{headings[view.index]} {'; '.join(sides)}")
        parts.append(tail)
        return "\n".join(parts)
    parts = [f"{before}{speed:.1f}{after}{_lane_change(scene, minimal=False)}\nLane info:"]
    for view in scene.lanes:
        parts.append(headings[view.index])
        for where, count, gap in (("ahead", view.ahead, view.leader),
                                  ("behind", view.behind, view.follower)):  # fmt: skip
            parts.append(_side(count, gap, where, speed))
            if (view.index, where) in cutting:
                parts.append(_intruder(cutting[(view.index, where)], where, speed, False))
    return "\n".join(parts) + "\n\n" + tail
