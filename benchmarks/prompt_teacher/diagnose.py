"""Why the careful teacher and the heuristic disagree on a state: what the prompt did not show.

The heuristic decides on the observation's geometry; the teacher only on the prompt. Where they
disagree, :func:`kind` removes from the observation, one at a time and cumulatively, what the
highway prompt does not carry, and names the first removal after which the heuristic answers as
the teacher did:

1. ``ego mid lane change``: the ego set on its lane's centre line, no lateral speed (the
   heuristic calls an ego off the centre or moving sideways "not settled": no lane change, and a
   corridor reaching into the lane it is heading for);
2. ``vehicle changing lanes or straddling``: every other vehicle on its own lane's centre line,
   no lateral speed (the heuristic's lateral corridor counts a vehicle in every lane its body
   reaches now or within a second);
3. ``2nd vehicle ahead``: only the nearest vehicle ahead and behind in each lane kept (the
   heuristic checks the room to brake for every vehicle ahead);
4. ``rounding``: gaps to 1 m and speeds to 0.5 m/s, as the prompt prints them.

A disagreement that none of these removes is ``rules`` (the two decide differently on the same
information). The observation's other rows keep their absolute positions and velocities.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any

from oracle_service.contract.schemas import LANE_WIDTH, Observation
from oracle_service.domain.heuristic import decide
from oracle_service.domain.scene import VEHICLE_LENGTH, analyse

Body = dict[str, Any]

KINDS = (
    "ego mid lane change",
    "vehicle changing lanes or straddling",
    "2nd vehicle ahead",
    "rounding",
    "rules",
)


def heuristic_action(body: Body) -> str:
    return decide(analyse(Observation.model_validate(body))).action.name


def _present(body: Body) -> list[int]:
    return [i for i, row in enumerate(body["kinematics"]) if i > 0 and row[0] == 1.0]


def _lanes(body: Body) -> list[int]:
    """The lane of every row as the scene reads it (stated, else from the absolute y)."""
    scene = analyse(Observation.model_validate(body))
    lanes = [scene.ego_lane] + [0] * (len(body["kinematics"]) - 1)
    for v in scene.vehicles:
        lanes[v.row] = v.lane
    return lanes


def settle_ego(body: Body) -> Body:
    """The ego on its lane's centre line with no lateral speed; the others where they were."""
    out = copy.deepcopy(body)
    rows = out["kinematics"]
    lane = _lanes(body)[0]
    _, _, y, vx, vy = rows[0]
    new_y = lane * LANE_WIDTH
    speed = math.hypot(vx, vy)
    rows[0][2], rows[0][3], rows[0][4] = new_y, speed, 0.0
    for i in _present(body):
        rows[i][2] += y - new_y  # relative: keep the absolute position
        rows[i][3] += vx - speed
        rows[i][4] += vy
    return out


def snap_others(body: Body) -> Body:
    """Every other vehicle on its lane's centre line, moving along the road only."""
    out = copy.deepcopy(body)
    rows = out["kinematics"]
    lanes = _lanes(body)
    _, _, ego_y, ego_vx, ego_vy = rows[0]
    for i in _present(body):
        vx = ego_vx + rows[i][3]
        vy = ego_vy + rows[i][4]
        rows[i][2] = lanes[i] * LANE_WIDTH - ego_y
        rows[i][3] = math.hypot(vx, vy) - ego_vx
        rows[i][4] = -ego_vy
    return out


def nearest_only(body: Body) -> Body:
    """Only the nearest vehicle ahead and behind in each lane (padding rows for the others)."""
    out = copy.deepcopy(body)
    rows = out["kinematics"]
    lanes = _lanes(body)
    keep: dict[tuple[int, bool], int] = {}
    for i in _present(body):
        key = (lanes[i], rows[i][1] >= 0.0)
        best = keep.get(key)
        if best is None or abs(rows[i][1]) < abs(rows[best][1]):
            keep[key] = i
    kept = set(keep.values())
    for i in _present(body):
        if i not in kept:
            rows[i] = [0.0] * len(rows[i])
            if out.get("vehicle_lanes") is not None:
                out["vehicle_lanes"][i] = -1
    return out


def round_numbers(body: Body) -> Body:
    """Ego speed to 0.5 m/s, gaps to 1 m, relative speeds to 0.5 m/s, as the prompt shows."""
    out = copy.deepcopy(body)
    rows = out["kinematics"]
    rows[0][3] = round(math.hypot(rows[0][3], rows[0][4]) * 2) / 2
    rows[0][4] = 0.0
    for i in _present(body):
        dx = rows[i][1]
        gap = round(abs(dx) - VEHICLE_LENGTH)
        rows[i][1] = math.copysign(gap + VEHICLE_LENGTH, dx) if dx != 0 else 0.0
        rows[i][3] = round(rows[i][3] * 2) / 2
    return out


STEPS: tuple[tuple[str, Callable[[Body], Body]], ...] = (
    ("ego mid lane change", settle_ego),
    ("vehicle changing lanes or straddling", snap_others),
    ("2nd vehicle ahead", nearest_only),
    ("rounding", round_numbers),
)


def kind(body: Body, teacher_action: str) -> str:
    """The first of :data:`KINDS` whose removal makes the heuristic answer ``teacher_action``."""
    current = body
    for name, step in STEPS:
        current = step(current)
        if heuristic_action(current) == teacher_action:
            return name
    return "rules"
