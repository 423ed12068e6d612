"""Hypothesis strategies: random valid highway and roundabout observations (request bodies)."""

from __future__ import annotations

from typing import Any

from hypothesis import strategies as st

from oracle_service.contract.schemas import ACTION_NAMES, LANE_WIDTH

LAST_ACTIONS = st.sampled_from([None, *ACTION_NAMES])
# Relative longitudinal offsets include the band where a vehicle overlaps the ego (|dx| < 5 m).
DX = st.one_of(st.floats(-120.0, 120.0), st.floats(-6.0, 6.0))
DVX = st.one_of(st.floats(-15.0, 15.0), st.sampled_from([0.0, 0.25, -0.25, 0.1]))


@st.composite
def highway_bodies(draw: st.DrawFn) -> dict[str, Any]:
    """A highway body: 1-5 lanes, 0-14 others ahead, behind and alongside, lanes stated or not."""
    lanes = draw(st.integers(1, 5))
    ego_lane = draw(st.integers(0, lanes - 1))
    ego_y = ego_lane * LANE_WIDTH + draw(st.floats(-1.4, 1.4))
    speed = draw(st.one_of(st.floats(0.0, 35.0), st.just(0.0)))
    ego_vy = draw(st.floats(-1.5, 1.5)) if speed > 2.0 else 0.0
    rows = [[1.0, draw(st.floats(0.0, 2000.0)), ego_y, speed, ego_vy]]
    stated = [ego_lane]
    for _ in range(draw(st.integers(0, 14))):
        lane = draw(st.integers(0, lanes - 1))
        y = lane * LANE_WIDTH + draw(st.floats(-1.9, 1.9))
        rows.append([1.0, draw(DX), y - ego_y, draw(DVX), draw(st.floats(-2.0, 2.0))])
        stated.append(lane)
    padding = draw(st.integers(0, 15 - len(rows)))
    rows += [[0.0] * 5 for _ in range(padding)]
    stated += [-1] * padding
    body: dict[str, Any] = {"env": "highway", "kinematics": rows, "lanes_count": lanes}
    if draw(st.booleans()):
        body["vehicle_lanes"] = stated
    last = draw(LAST_ACTIONS)
    if last is not None:
        body["last_action"] = last
    return body


@st.composite
def roundabout_bodies(draw: st.DrawFn) -> dict[str, Any]:
    """A roundabout body: 1-3 lanes, the ego anywhere near the ring, 0-14 others around it."""
    lanes = draw(st.integers(1, 3))
    ego_lane = draw(st.integers(0, lanes - 1))
    speed = draw(st.floats(0.0, 17.0))
    ego = [1.0, draw(st.floats(-60.0, 60.0)), draw(st.floats(-60.0, 60.0)), speed,
           draw(st.floats(-8.0, 8.0))]  # fmt: skip
    rows = [ego]
    stated = [ego_lane]
    for _ in range(draw(st.integers(0, 14))):
        rows.append(
            [1.0, draw(DX), draw(st.floats(-60.0, 60.0)), draw(DVX), draw(st.floats(-15.0, 15.0))]
        )
        stated.append(draw(st.integers(0, lanes - 1)))
    body: dict[str, Any] = {
        "env": "roundabout",
        "kinematics": rows,
        "lanes_count": lanes,
        "ego_lane": ego_lane,
        "vehicle_lanes": stated,
    }
    last = draw(LAST_ACTIONS)
    if last is not None:
        body["last_action"] = last
    return body
