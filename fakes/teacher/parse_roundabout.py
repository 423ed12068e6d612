"""The roundabout half of :func:`fakes.teacher.parse.read_scene`: the roundabout prompt's
text (every variant) → a :class:`~fakes.teacher.scene.RoundaboutScene`."""

from __future__ import annotations

import re

from fakes.teacher._text import (
    _FLAGS,
    _NUM,
    _collect,
    _find,
    _lane_count,
    _last_action,
    _lines,
    _quote,
    _variant,
)
from fakes.teacher.scene import RingLane, RingNeighbour, RoundaboutScene

_RB_ROAD = re.compile(r"^There (?:are|is) (\d+) lanes? on the roundabout: .*\.$", _FLAGS)
_RB_LANE = re.compile(r"^Current lane: Lane-(\d+)(?: \((?:inner|outer)\))?$", _FLAGS)
_RB_SPEED = re.compile(rf"^Current speed: ({_NUM}) m/s$", _FLAGS)
_RB_EGO_MIN = re.compile(
    rf"^Ego: Lane-(\d+), ({_NUM}) m/s; lanes Lane-0 \(inner\) to Lane-(\d+)\.$", _FLAGS
)
_RB_INFO = re.compile(r"^Lane-(\d+): (.*)$", _FLAGS)
_RB_SIDE = re.compile(
    rf"(?:No vehicles (ahead|behind)\.|(\d+) vehicle\(s\) (ahead|behind), closest ({_NUM}) m "
    rf"away(?:, closing in at ({_NUM}) m/s)?\.)",
    _FLAGS,
)
_RB_SIDE_MIN = re.compile(rf"^(ahead|behind) (?:none|(\d+), closest ({_NUM}) m)$", _FLAGS)


def _ring_sides(
    text: str, lane: int, minimal: bool
) -> tuple[RingNeighbour | None, RingNeighbour | None]:
    sides: dict[str, RingNeighbour | None] = {}
    if minimal:
        for part in (p.strip() for p in text.split(";")):
            match = _RB_SIDE_MIN.match(part)
            if match is None:
                raise ValueError(f"cannot read the lane info of Lane-{lane}: {_quote(part)}")
            where, count, distance = match.groups()
            sides[where.lower()] = (
                None if count is None else RingNeighbour(int(count), float(distance), None)
            )
    else:
        rest = text.strip()
        while rest:
            match = _RB_SIDE.match(rest)
            if match is None:
                raise ValueError(f"cannot read the lane info of Lane-{lane}: {_quote(rest)}")
            empty, count, where, distance, closing = match.groups()
            if empty is not None:
                sides[empty.lower()] = None
            else:
                speed = float(closing) if closing is not None else 0.0
                sides[where.lower()] = RingNeighbour(int(count), float(distance), speed)
            rest = rest[match.end() :].strip()
    for where in ("ahead", "behind"):
        if where not in sides:
            raise ValueError(f"lane info of Lane-{lane} does not say what is {where}")
    return sides["ahead"], sides["behind"]


def read_roundabout(text: str) -> RoundaboutScene:
    lines = _lines(text)
    minimal = lines[0].lower().startswith("ego:")
    if minimal:
        ego_match = _find(lines, _RB_EGO_MIN, "ego ('Ego: Lane-N, S m/s; lanes ...')")
        ego, speed = int(ego_match.group(1)), float(ego_match.group(2))
        lanes_count = int(ego_match.group(3)) + 1
    else:
        lanes_count = int(_find(lines, _RB_ROAD, "roundabout lanes").group(1))
        ego = int(_find(lines, _RB_LANE, "current lane ('Current lane: Lane-N')").group(1))
        speed = float(_find(lines, _RB_SPEED, "current speed ('Current speed: S m/s')").group(1))
    _lane_count(lanes_count, ego)
    found: dict[int, tuple[RingNeighbour | None, RingNeighbour | None]] = {}
    for line in lines:
        match = _RB_INFO.match(line)
        if match:
            index = int(match.group(1))
            found[index] = _ring_sides(match.group(2), index, minimal)
    sides_by_lane = _collect(found, lanes_count, "roundabout")
    lanes = tuple(RingLane(i, ahead, behind) for i, (ahead, behind) in enumerate(sides_by_lane))
    return RoundaboutScene(
        _variant(text, minimal), lanes_count, ego, speed, lanes, _last_action(text, minimal)
    )
