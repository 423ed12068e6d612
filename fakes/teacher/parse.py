"""Prompt text → a typed scene: what a reader of the oracle's prompt can know, and no more.

:func:`read_scene` takes the *user* part of a prompt the oracle wrote (highway or roundabout,
variant ``full``, ``no_verification`` or ``minimal``) and returns a :class:`HighwayScene` or a
:class:`RoundaboutScene` holding the numbers exactly as the text shows them: the lanes and which
of them lie left and right, the ego lane and speed and a lane change under way, for every lane
the number of vehicles ahead and behind and the closest one's gap, relative speed, time gap and
time to collision (highway) or centre distance and closing speed (roundabout), and the last
action.

It reads text only: nothing here knows the observation the prompt was written from. Text it
cannot read raises ``ValueError`` naming the line or the part that is missing or malformed.

The types and their units are in :mod:`fakes.teacher.scene`; the roundabout's reader is
:mod:`fakes.teacher.parse_roundabout`, the pieces both use :mod:`fakes.teacher._text`.
"""

from __future__ import annotations

import re

from fakes.teacher._text import (
    _FLAGS,
    _NUM,
    _SIGNED,
    _collect,
    _find,
    _lane_count,
    _last_action,
    _lines,
    _quote,
    _time,
    _variant,
)
from fakes.teacher.parse_roundabout import read_roundabout
from fakes.teacher.scene import (
    INF,
    TTC_OVER,
    HighwayLane,
    HighwayScene,
    Neighbour,
    RingLane,
    RingNeighbour,
    RoundaboutScene,
    Scene,
    Variant,
)

__all__ = [  # the scene types too, for callers that took them from here
    "TTC_OVER",
    "HighwayLane",
    "HighwayScene",
    "Neighbour",
    "RingLane",
    "RingNeighbour",
    "RoundaboutScene",
    "Scene",
    "Variant",
    "read_scene",
]

# ------------------------------------------------------------------- the highway patterns

_HW_ROAD = re.compile(r"^The road has (\d+) lanes?: (.*)\.$", _FLAGS)
_HW_EGO = re.compile(rf"^Ego vehicle: you are in Lane-(\d+), driving at ({_NUM}) m/s\.$", _FLAGS)
_HW_EGO_MIN = re.compile(
    rf"^Ego: Lane-(\d+), ({_NUM}) m/s; road Lane-0 \(leftmost\) to Lane-(\d+) \(rightmost\); "
    r"left (Lane-\d+|none \(no lane\)); right (Lane-\d+|none \(no lane\))"
    r"(?:; changing lanes to Lane-(\d+)|; completing a lane change into Lane-(\d+))?\.$",
    _FLAGS,
)
_HW_CHANGING = re.compile(r"^You are changing lanes from Lane-(\d+) to Lane-(\d+)\.$", _FLAGS)
_HW_COMPLETING = re.compile(r"^You are completing a lane change into Lane-(\d+)\.$", _FLAGS)
_HW_HEADING = re.compile(r"^Lane-(\d+) \((?:your lane|on your (?:left|right)|\d+ lanes to your "
                         r"(?:left|right))\):(.*)$", _FLAGS)  # fmt: skip
_HW_SIDE = re.compile(
    rf"^(ahead|behind): (?:none|(\d+) vehicle\(s\), (?:the closest is alongside you "
    rf"\(overlapping by ({_NUM}) m\)|the closest ({_NUM}) m (?:ahead|behind)), relative speed "
    rf"({_SIGNED}) m/s, time gap (n/a \(standing still\)|{_NUM} s), (not closing|closing slowly, "
    rf"time to collision over {_NUM} s|closing, time to collision ({_NUM}) s))$",
    _FLAGS,
)
_HW_IN = re.compile(
    rf"^(ahead|behind), reaching in from Lane-(\d+): (?:alongside you \(overlapping by ({_NUM}) "
    rf"m\)|({_NUM}) m (?:ahead|behind)), relative speed ({_SIGNED}) m/s, time gap (n/a \(standing "
    rf"still\)|{_NUM} s), (not closing|closing slowly, time to collision over {_NUM} s|closing, "
    rf"time to collision ({_NUM}) s)$",
    _FLAGS,
)
_HW_IN_MIN = re.compile(
    rf"^(ahead|behind) reaching in from Lane-(\d+): ({_SIGNED}) m, ({_SIGNED}) m/s, time gap "
    rf"(n/a \(standing still\)|{_NUM} s), (not closing|TTC over {_NUM} s|TTC ({_NUM}) s)$",
    _FLAGS,
)
_HW_SIDE_MIN = re.compile(
    rf"^(ahead|behind) (?:none|(\d+), closest ({_SIGNED}) m, ({_SIGNED}) m/s, time gap "
    rf"(n/a \(standing still\)|{_NUM} s), (not closing|TTC over {_NUM} s|TTC ({_NUM}) s))$",
    _FLAGS,
)


# ----------------------------------------------------------------------------- the highway


def _highway_side(match: re.Match[str], minimal: bool, reaching_in: bool) -> Neighbour | None:
    """The vehicle a side's match describes (``reaching_in``: its group 2 is its lane)."""
    if match.group(2) is None:
        return None
    if minimal:
        _, count, gap, rel, headway, closing, ttc = match.groups()
        gap_m = float(gap)
    else:
        _, count, overlap, gap, rel, headway, closing, ttc = match.groups()
        gap_m = -float(overlap) if overlap is not None else float(gap)
    if ttc is not None:
        collision = float(ttc)
    elif closing.lower() == "not closing":
        collision = INF
    else:
        collision = TTC_OVER
    if reaching_in:
        return Neighbour(1, gap_m, float(rel), _time(headway), collision, int(count))
    return Neighbour(int(count), gap_m, float(rel), _time(headway), collision)


def _highway_sides(text: str, lane: int, minimal: bool) -> dict[str, Neighbour | None]:
    """The parts of one lane's text (lines, or one ``;``-joined line): ``"ahead"``,
    ``"behind"`` and, when shown, ``"ahead_in"`` / ``"behind_in"`` (vehicles reaching in)."""
    parts = [p.strip() for p in text.split(";")] if minimal else _lines(text)
    side, reaching_in = (_HW_SIDE_MIN, _HW_IN_MIN) if minimal else (_HW_SIDE, _HW_IN)
    sides: dict[str, Neighbour | None] = {}
    for part in parts:
        match = reaching_in.match(part)
        if match is not None:
            key = f"{match.group(1).lower()}_in"
            if int(match.group(2)) == lane:
                raise ValueError(f"prompt says a vehicle of Lane-{lane} reaches into its own lane")
        else:
            match = side.match(part)
            if match is None:
                raise ValueError(f"cannot read the lane info of Lane-{lane}: {_quote(part)}")
            key = match.group(1).lower()
        sides[key] = _highway_side(match, minimal, key.endswith("_in"))
    for where in ("ahead", "behind"):
        if where not in sides:
            raise ValueError(f"lane info of Lane-{lane} does not say what is {where}")
    return sides


_HW_LEFT = re.compile(r"\bLane-(\d+) is on your left\b", _FLAGS)
_HW_RIGHT = re.compile(r"\bLane-(\d+) is on your right\b", _FLAGS)


def _highway_neighbours(lines: list[str], ego: int) -> tuple[bool, bool]:
    """Whether the sentence after the ego line puts a lane on the ego's left and right."""
    at = next((i for i, line in enumerate(lines) if _HW_EGO.match(line)), None)
    sentence = lines[at + 1] if at is not None and at + 1 < len(lines) else ""
    lowered = sentence.lower()
    neither = "no lane on your left or on your right" in lowered
    result = []
    for side, pattern in (("left", _HW_LEFT), ("right", _HW_RIGHT)):
        named = pattern.search(sentence)
        absent = neither or f"no lane on your {side}" in lowered
        if (named is None) == (not absent):
            raise ValueError(
                f"prompt does not say whether a lane lies on the ego's {side}: {_quote(sentence)}"
            )
        if named is not None and int(named.group(1)) != ego + (1 if side == "right" else -1):
            raise ValueError(f"prompt puts {named.group(0)!r} next to the ego in Lane-{ego}")
        result.append(named is not None)
    return result[0], result[1]


def _lane_change(
    changing: str | None, completing: str | None, ego: int, lanes_count: int
) -> int | None:
    """The lane a lane change under way leads into, checked against the road."""
    if changing is not None:
        target = int(changing)
        if target == ego:
            raise ValueError(f"prompt says the ego changes lanes from Lane-{ego} to its own lane")
    elif completing is not None:
        target = int(completing)
        if target != ego:
            raise ValueError(
                f"prompt says the ego in Lane-{ego} completes a lane change into Lane-{target}"
            )
    else:
        return None
    if not 0 <= target < lanes_count:
        raise ValueError(f"prompt's lane change leads to Lane-{target}, off the road")
    return target


def _read_highway(text: str) -> HighwayScene:
    lines = _lines(text)
    minimal = lines[0].lower().startswith("ego:")
    if minimal:
        ego_match = _find(lines, _HW_EGO_MIN, "ego ('Ego: Lane-N, S m/s; road ...')")
        ego, speed = int(ego_match.group(1)), float(ego_match.group(2))
        lanes_count = int(ego_match.group(3)) + 1
        has_left = not ego_match.group(4).lower().startswith("none")
        has_right = not ego_match.group(5).lower().startswith("none")
        changing, completing = ego_match.group(6), ego_match.group(7)
    else:
        road = _find(lines, _HW_ROAD, "road ('The road has N lanes: ...')")
        ego_match = _find(lines, _HW_EGO, "ego ('Ego vehicle: you are in Lane-N, ...')")
        lanes_count = int(road.group(1))
        ego, speed = int(ego_match.group(1)), float(ego_match.group(2))
        has_left, has_right = _highway_neighbours(lines, ego)
        change = next((m for line in lines if (m := _HW_CHANGING.match(line))), None)
        done = next((m for line in lines if (m := _HW_COMPLETING.match(line))), None)
        if change is not None and int(change.group(1)) != ego:
            raise ValueError(
                f"prompt's lane change starts in Lane-{change.group(1)}, not Lane-{ego}"
            )
        changing = change.group(2) if change else None
        completing = done.group(1) if done else None
    _lane_count(lanes_count, ego)
    if has_left != (ego > 0) or has_right != (ego + 1 < lanes_count):
        raise ValueError(
            f"prompt's left/right lanes (left: {has_left}, right: {has_right}) disagree with "
            f"Lane-{ego} of {lanes_count}"
        )
    found: dict[int, dict[str, Neighbour | None]] = {}
    current: int | None = None
    body: dict[int, list[str]] = {}
    for line in lines:
        heading = _HW_HEADING.match(line)
        if heading:
            current = int(heading.group(1))
            body[current] = [heading.group(2).strip()] if heading.group(2).strip() else []
        elif current is not None and line.lower().startswith(("ahead", "behind")):
            body[current].append(line)
        else:
            current = None
    for index, parts in body.items():
        found[index] = _highway_sides("\n".join(parts), index, minimal)
    sides_by_lane = _collect(found, lanes_count, "highway")
    for sides in sides_by_lane:
        for n in sides.values():
            if n is not None and n.from_lane is not None and not 0 <= n.from_lane < lanes_count:
                raise ValueError(f"prompt has a vehicle reaching in from Lane-{n.from_lane}, "
                                 f"off the {lanes_count}-lane road")  # fmt: skip
    lanes = tuple(
        HighwayLane(i, p["ahead"], p["behind"], p.get("ahead_in"), p.get("behind_in"))
        for i, p in enumerate(sides_by_lane)
    )
    return HighwayScene(
        _variant(text, minimal), lanes_count, ego, speed, has_left, has_right, lanes,
        _last_action(text, minimal), _lane_change(changing, completing, ego, lanes_count),
    )  # fmt: skip


def read_scene(user_text: str) -> Scene:
    """The scene a prompt's user part describes; ``ValueError`` says what could not be read.

    The env is told by the text itself: the highway's "The road has ..." / "road Lane-0
    (leftmost) ..." against the roundabout's "... on the roundabout" / "lanes Lane-0 (inner)".
    """
    if not isinstance(user_text, str):
        raise TypeError(f"prompt text must be str, got {type(user_text).__name__}")
    lines = _lines(user_text)
    if not lines:
        raise ValueError("prompt text is empty")
    head = " ".join(lines[:3]).lower()
    if "the road has" in head or "; road lane-0 (leftmost)" in head:
        return _read_highway(user_text)
    if "on the roundabout" in head or "; lanes lane-0 (inner)" in head:
        return read_roundabout(user_text)
    raise ValueError(
        f"prompt describes neither a highway nor a roundabout scene: it begins {_quote(lines[0])}"
    )
