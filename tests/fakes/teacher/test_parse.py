"""The teacher's reader: every prompt the oracle writes, in every variant, read back exactly."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings

from fakes.teacher import HighwayScene, PromptTeacher, RoundaboutScene, read_scene
from fakes.teacher.scene import TTC_OVER
from oracle_service.contract.schemas import ACTION_NAMES, PROMPT_VARIANTS, Observation
from oracle_service.domain.parsing import parse_action
from oracle_service.domain.prompts import build_prompt
from oracle_service.domain.prompts.highway import _reaching_in
from oracle_service.domain.scene import Scene, analyse, lane_change_target
from tests.fakes.teacher.scenes import highway_bodies, roundabout_bodies

TEACHERS = [PromptTeacher("careful"), PromptTeacher("assertive")]


def half(value: float) -> float:
    return round(value * 2) / 2


def scene_of(body: dict[str, Any]) -> Scene:
    return analyse(Observation.model_validate(body))


def check_highway(parsed: HighwayScene, scene: Scene, variant: str) -> None:
    assert parsed.variant == variant
    assert (parsed.lanes_count, parsed.ego_lane) == (scene.lanes_count, scene.ego_lane)
    assert parsed.ego_speed == half(scene.ego_speed)
    assert parsed.has_left == (scene.left is not None)
    assert parsed.has_right == (scene.right is not None)
    assert parsed.last_action == scene.last_action
    assert parsed.lane_change == lane_change_target(scene)
    # The vehicles reaching in from another lane: the ones the prompt module picked.
    reaching = _reaching_in(scene)
    for lane in parsed.lanes:
        for where, side in (("ahead", lane.ahead_in), ("behind", lane.behind_in)):
            other = reaching.get((lane.index, where))
            if other is None:
                assert side is None
                continue
            assert side is not None and (side.from_lane, side.count) == (other.lane, 1)
            assert side.gap == round(abs(other.dx) - 5.0)
            assert side.relative_speed == half(other.dvx)
    for lane, view in zip(parsed.lanes, scene.lanes, strict=True):
        assert lane.index == view.index
        for side, gap, count in ((lane.ahead, view.leader, view.ahead),
                                 (lane.behind, view.follower, view.behind)):  # fmt: skip
            if gap is None:
                assert side is None
                continue
            assert side is not None
            assert (side.count, side.gap) == (count, round(gap.gap))
            assert side.relative_speed == half(gap.relative_speed)
            # The times are the ones the prompt derives from the rounded numbers, to 0.1 s.
            ahead = side is lane.ahead
            behind_speed = parsed.ego_speed + (0.0 if ahead else side.relative_speed)
            closing = -side.relative_speed if ahead else side.relative_speed
            clear = max(side.gap, 0.0)
            if behind_speed > 0:
                assert side.time_gap == pytest.approx(clear / behind_speed, abs=0.05 + 1e-9)
            else:
                assert math.isinf(side.time_gap)
            if closing <= 0:
                assert math.isinf(side.ttc)
            elif clear / closing > TTC_OVER:
                assert side.ttc == TTC_OVER
            else:
                assert side.ttc == pytest.approx(clear / closing, abs=0.05 + 1e-9)


def check_roundabout(parsed: RoundaboutScene, scene: Scene, variant: str) -> None:
    assert parsed.variant == variant
    assert (parsed.lanes_count, parsed.ego_lane) == (scene.lanes_count, scene.ego_lane)
    assert parsed.ego_speed == half(scene.ego_speed)
    assert parsed.last_action == scene.last_action
    for lane in parsed.lanes:
        for side, ahead in ((lane.ahead, True), (lane.behind, False)):
            there = [v for v in scene.vehicles if v.lane == lane.index and (v.dx >= 0) == ahead]
            if not there:
                assert side is None
                continue
            assert side is not None and side.count == len(there)
            assert side.distance == round(min(v.distance for v in there))
            assert (side.closing is None) == (variant == "minimal")
            assert side.closing is None or side.closing >= 0.0


def check_answers(user: str, lanes_count: int, ego_lane: int) -> set[str]:
    """Every teacher answers one action, the same twice, never off the road; the oracle's own
    answer parser reads it back."""
    actions = set()
    for teacher in TEACHERS:
        answer = teacher("system text is not read", user)
        assert answer == teacher("another system text", user)
        action = answer.splitlines()[-1].removeprefix("Final decision: ")
        assert action in ACTION_NAMES
        assert parse_action(answer).name == action
        assert not (action == "LANE_LEFT" and ego_lane == 0)
        assert not (action == "LANE_RIGHT" and ego_lane == lanes_count - 1)
        actions.add(f"{teacher.profile.name}:{action}")
    return actions


@settings(max_examples=150, deadline=None)
@given(highway_bodies())
def test_highway_prompts_read_back_in_every_variant(body: dict[str, Any]) -> None:
    scene = scene_of(body)
    decisions = []
    for variant in PROMPT_VARIANTS:
        user = build_prompt(scene, variant).user
        parsed = read_scene(user)
        assert isinstance(parsed, HighwayScene)
        check_highway(parsed, scene, variant)
        decisions.append(check_answers(user, scene.lanes_count, scene.ego_lane))
    # Every highway variant shows the same numbers, so each teacher decides the same.
    assert all(d == decisions[0] for d in decisions)


@settings(max_examples=100, deadline=None)
@given(roundabout_bodies())
def test_roundabout_prompts_read_back_in_every_variant(body: dict[str, Any]) -> None:
    scene = scene_of(body)
    for variant in PROMPT_VARIANTS:
        user = build_prompt(scene, variant).user
        parsed = read_scene(user)
        assert isinstance(parsed, RoundaboutScene)
        check_roundabout(parsed, scene, variant)
        check_answers(user, scene.lanes_count, scene.ego_lane)


HIGHWAY = build_prompt(
    scene_of({"env": "highway", "kinematics": [[1, 0, 4, 25, 0], [1, 30, 0, -2, 0]]})
).user
CHANGING = build_prompt(scene_of({"env": "highway", "kinematics": [[1, 0, 3, 25, -1.5]]})).user
REACHING = build_prompt(
    scene_of({"env": "highway", "kinematics": [[1, 0, 8, 25, 0], [1, 20, -2.2, -3, 0]]})
).user


def test_a_vehicle_reaching_in_is_read() -> None:
    lane = read_scene(REACHING).lanes[2]
    assert lane.ahead is None and lane.ahead_in is not None
    assert (lane.ahead_in.from_lane, lane.ahead_in.gap, lane.ahead_in.relative_speed) == (1, 15, -3)


def test_a_lane_change_under_way_is_read() -> None:
    assert "You are changing lanes from Lane-1 to Lane-0." in CHANGING
    parsed = read_scene(CHANGING)
    assert isinstance(parsed, HighwayScene) and parsed.lane_change == 0
    assert read_scene(HIGHWAY).lane_change is None  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("", "empty"),
        ("I think it depends.", "neither a highway nor a roundabout"),
        (HIGHWAY.replace("Ego vehicle: you are in Lane-1", "Ego vehicle: somewhere"), "no ego"),
        (HIGHWAY.replace("driving at 25.0 m/s", "driving fast"), "no ego"),
        (HIGHWAY.replace("Lane-2 (on your right):", "Lane-2 (unknown):"), "Lane-2"),
        (HIGHWAY.replace("relative speed -2.0 m/s", "relative speed slow"), "Lane-1"),
        (HIGHWAY.replace("  behind: none\nLane-2", "Lane-2"), "what is behind"),
        (HIGHWAY.replace("Lane-0 is on your left and ", ""), "on the ego's left"),
        (HIGHWAY.replace("Your last action was none", "Your last action was odd"), "last action"),
        (HIGHWAY.replace("you are in Lane-1", "you are in Lane-7"), "Lane-7"),
        (CHANGING.replace("to Lane-0.", "to Lane-1."), "from Lane-1 to its own lane"),
        (CHANGING.replace("from Lane-1", "from Lane-2"), "starts in Lane-2"),
        (CHANGING.replace("to Lane-0.", "to Lane-9."), "Lane-9, off the road"),
        (REACHING.replace("in from Lane-1:", "in from Lane-2:"), "reaches into its own lane"),
        (REACHING.replace("in from Lane-1:", "in from Lane-6:"), "from Lane-6, off the"),
        (REACHING.replace("in from Lane-1: 15 m", "in from Lane-1: near"), "Lane-2"),
    ],
)
def test_unreadable_text_is_a_value_error_saying_what(text: str, says: str) -> None:
    with pytest.raises(ValueError, match=says):
        read_scene(text)


def test_non_text_is_a_type_error() -> None:
    with pytest.raises(TypeError, match="str"):
        read_scene(b"The road has 4 lanes")  # type: ignore[arg-type]


def test_unknown_profile_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"'reckless'.*assertive.*careful"):
        PromptTeacher("reckless")
