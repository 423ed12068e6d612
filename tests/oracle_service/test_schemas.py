"""The wire contract: what a valid observation is, and what each invalid one is told."""

from __future__ import annotations

import json
import math

import pytest
from pydantic import ValidationError

from oracle_service.contract.schemas import (
    ACTION_NAMES,
    MAX_BATCH,
    Action,
    BackendConfig,
    BatchRequest,
    BatchResponse,
    Observation,
    Recommendation,
    batch_too_large,
    lane_of_y,
)
from oracle_service.errors import BatchTooLarge

EGO = [1.0, 100.0, 8.0, 25.0, 0.0]


def obs(**overrides):
    body = {"env": "highway", "kinematics": [EGO, [1.0, 20.0, 0.0, -2.0, 0.0]]}
    body.update(overrides)
    return body


def error_text(body) -> str:
    with pytest.raises(ValidationError) as info:
        Observation(**body)
    return str(info.value)


def test_contract_example_is_valid():
    o = Observation(
        env="highway",
        kinematics=[[1, 177.4, 12.0, 25.0, 0.0], [1, 18.1, -4.0, -3.9, 0.0]],
        lanes_count=4,
        ego_lane=3,
        vehicle_lanes=[3, 2],
        last_action="FASTER",
        prompt="full",
    )
    assert o.road_lanes == 4
    assert o.kinematics[1] == [1.0, 18.1, -4.0, -3.9, 0.0]


def test_defaults():
    o = Observation(**obs())
    assert o.prompt == "full"
    assert o.road_lanes == 4
    assert o.last_action is None


def test_actions_match_highway_env():
    assert [a.name for a in Action] == ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER"]
    assert [int(a) for a in Action] == [0, 1, 2, 3, 4]


@pytest.mark.parametrize(
    ("y", "lane"), [(0.0, 0), (1.9, 0), (2.1, 1), (4.0, 1), (-1.9, 0), (12.0, 3), (10.0, 3)]
)
def test_lane_of_y(y, lane):
    assert lane_of_y(y) == lane


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"env": "parking"}, "env"),
        ({"kinematics": []}, "kinematics"),
        ({"kinematics": [EGO] * 16}, "at most 15"),
        ({"kinematics": [[1.0, 2.0, 3.0]]}, "at least 5"),
        ({"kinematics": [[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]]}, "at most 5"),
        ({"kinematics": [[1.0, math.nan, 0.0, 20.0, 0.0]]}, "finite"),
        ({"kinematics": [[1.0, math.inf, 0.0, 20.0, 0.0]]}, "finite"),
        ({"kinematics": [[1.0, "ten", 0.0, 20.0, 0.0]]}, "kinematics"),
        ({"kinematics": [[0.5, 1.0, 0.0, 20.0, 0.0]]}, "presence must be 0 or 1"),
        ({"kinematics": [[0.0, 1.0, 0.0, 20.0, 0.0]]}, "row 0 is the ego"),
        ({"kinematics": [[1.0, 1e9, 0.0, 20.0, 0.0]]}, "less than or equal to 100000"),
        ({"last_action": "BRAKE"}, "last_action"),
        ({"prompt": "verbose"}, "prompt"),
        ({"lanes_count": 0}, "lanes_count"),
        ({"ego_lane": 5}, "ego_lane 5 is not below lanes_count 4"),
        ({"ego_lane": 0}, "ego_lane = 0 disagrees with ego at y = 8 m (lane 2"),
        ({"vehicle_lanes": [2]}, "vehicle_lanes has 1 entries but kinematics has 2 rows"),
        ({"vehicle_lanes": [2, 7]}, "vehicle_lanes[1] = 7 is not a lane"),
        ({"vehicle_lanes": [2, 3]}, "vehicle_lanes[1] = 3 disagrees with row 1"),
        ({"vehicle_lanes": [2, -1]}, "vehicle_lanes[1] = -1"),
        ({"ego_lane": 1, "vehicle_lanes": [2, 2]}, "ego_lane 1 disagrees with vehicle_lanes[0]"),
        ({"lanes_count": 2}, "off a 2-lane road"),
        ({"kinematics": [EGO, [1.0, 10.0, 30.0, 0.0, 0.0]]}, "row 1 at y = 38 m is off"),
        ({"extra": 1}, "extra"),
    ],
)
def test_bad_observations_name_the_problem(overrides, needle):
    assert needle in error_text(obs(**overrides))


def test_roundabout_needs_lanes():
    text = error_text({"env": "roundabout", "kinematics": [[1.0, 2.0, 40.0, 0.0, -8.0]]})
    assert "ego_lane and vehicle_lanes required for env 'roundabout'" in text


def test_roundabout_takes_lanes_as_given():
    o = Observation(
        env="roundabout",
        kinematics=[[1.0, 2.0, 40.0, 0.0, -8.0], [1.0, 10.0, -20.0, -5.0, 3.0]],
        ego_lane=0,
        vehicle_lanes=[0, 1],
    )
    assert o.road_lanes == 2


def test_padding_rows_may_have_unknown_lane():
    o = Observation(**obs(kinematics=[EGO, [0.0, 0.0, 0.0, 0.0, 0.0]], vehicle_lanes=[2, -1]))
    assert o.vehicle_lanes == [2, -1]


def test_lane_changing_vehicle_within_tolerance():
    # Half-way between lanes 1 and 2 (y = 6 m): either lane is consistent.
    for lane in (1, 2):
        Observation(**obs(kinematics=[[1.0, 0.0, 6.0, 25.0, 1.0]], ego_lane=lane))


def test_batch_limit_is_its_own_error():
    item = obs()
    BatchRequest(items=[item] * MAX_BATCH)
    bad = {**item, "env": "nowhere"}  # items past the limit are never validated
    body = json.dumps({"items": [bad] * (MAX_BATCH + 1)})
    with pytest.raises(ValidationError) as info:
        BatchRequest.model_validate_json(body)
    errors = info.value.errors()
    assert [e["type"] for e in errors] == ["too_long"]
    too_large = batch_too_large(errors)
    assert isinstance(too_large, BatchTooLarge)
    assert "1025 items exceeds the limit of 1024" in str(too_large)
    assert batch_too_large([]) is None
    with pytest.raises(ValidationError):
        BatchRequest(items=[])


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ({"chain": []}, "at least 1"),
        ({"chain": ["cache", "gpt5"]}, "chain"),
        ({"chain": ["cache", "cache"]}, "appears twice"),
        ({"chain": ["heuristic"], "surrogate_min_confidence": 1.5}, "less than or equal to 1"),
    ],
)
def test_bad_backend_config(body, needle):
    with pytest.raises(ValidationError) as info:
        BackendConfig(**body)
    assert needle in str(info.value)


def test_budget_limits_fit_the_ledger():
    from oracle_service.budget.schemas import BudgetUpdate

    BudgetUpdate(limit_calls=10**15, limit_usd=1e12)
    for bad in ({"limit_calls": 10**37}, {"limit_usd": float("inf")}, {"limit_usd": 1e13}):
        with pytest.raises(ValidationError):
            BudgetUpdate(**bad)


ANSWER = {
    "action": 4,
    "label": "SLOWER",
    "source": "cache",
    "confidence": 1.0,
    "prompt_id": "sha256:" + "0" * 64,
    "latency_ms": 0.3,
    "rationale": None,
    "fallback": False,
    "deferred": False,
}


def test_unsafe_is_an_additive_field():
    # An answer of an older service (or a client's stored one) still validates: nothing unsafe.
    assert Recommendation.model_validate(ANSWER).unsafe == []
    assert BatchResponse.model_validate({"items": [ANSWER]}).items[0].unsafe == []
    rec = Recommendation.model_validate({**ANSWER, "unsafe": ["IDLE", "FASTER"]})
    assert rec.unsafe == ["IDLE", "FASTER"]
    assert json.loads(rec.model_dump_json())["unsafe"] == ["IDLE", "FASTER"]


@pytest.mark.parametrize(
    ("unsafe", "needle"),
    [(list(ACTION_NAMES), "at most 4"), (["BRAKE"], "LANE_LEFT"), ("IDLE", "list")],
)
def test_unsafe_holds_action_names_never_all_five(unsafe, needle):
    with pytest.raises(ValidationError) as info:
        Recommendation.model_validate({**ANSWER, "unsafe": unsafe})
    assert needle in str(info.value)


def test_unsafe_in_the_schema():
    field = Recommendation.model_json_schema()["properties"]["unsafe"]
    assert field["items"]["enum"] == list(ACTION_NAMES) and field["maxItems"] == 4
    assert field["default"] == [] and "unsafe" in field["description"]
    assert "unsafe" not in Recommendation.model_json_schema().get("required", [])
