"""The prompts: thesis text, cacheable static part, rounding, variants and prompt ids."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oracle_service.contract.schemas import ENV_NAMES, PROMPT_VARIANTS, Observation
from oracle_service.domain.prompts import (
    Prompt,
    build_prompt,
    describe_variants,
    prompt_id,
)
from oracle_service.domain.scene import Scene, analyse

FORMAT_LINE = "Final decision: <final decision>"
ENVS = ENV_NAMES


def highway(
    others: Sequence[tuple[int, float, float]] = (),
    ego_lane: int = 2,
    speed: float = 25.0,
    lanes: int = 4,
    last: str | None = None,
    dy: float = 0.0,
) -> Scene:
    """A highway scene; ``others`` are (lane, dx [m], dvx [m/s]) relative to the ego."""
    rows = [[1.0, 100.0, 4.0 * ego_lane, speed, 0.0]]
    rows += [[1.0, dx, 4.0 * (lane - ego_lane) + dy, dvx, 0.0] for lane, dx, dvx in others]
    return analyse(Observation(env="highway", kinematics=rows, lanes_count=lanes, last_action=last))


def roundabout(
    others: Sequence[tuple[int, float, float, float, float]] = (),
    ego_lane: int = 1,
    speed: float = 8.0,
    last: str | None = None,
) -> Scene:
    """A roundabout scene, ego heading +x; ``others`` are (lane, x, y, vx, vy) relative."""
    rows = [[1.0, 20.0, -20.0, speed, 0.0]] + [[1.0, *other[1:]] for other in others]
    lanes = [ego_lane] + [other[0] for other in others]
    return analyse(
        Observation(
            env="roundabout",
            kinematics=rows,
            ego_lane=ego_lane,
            vehicle_lanes=lanes,
            last_action=last,
        )
    )


def busy_highway(**kwargs) -> Scene:
    return highway(
        [(2, 30.0, -2.0), (2, 60.0, 0.0), (2, -20.0, 1.0), (1, 12.0, 0.5), (3, -8.0, 3.0)],
        **kwargs,
    )


def busy_roundabout(**kwargs) -> Scene:
    return roundabout(
        [(0, 12.0, -4.0, -2.0, 0.0), (1, -10.0, 0.0, 2.0, 0.0), (1, 25.0, 0.0, 0.0, 0.0)],
        **kwargs,
    )


SCENES = {
    "highway": [
        busy_highway(),
        busy_highway(ego_lane=0, speed=31.3, last="FASTER"),
        highway(ego_lane=3, speed=18.0, last="LANE_RIGHT"),
        highway(lanes=3, ego_lane=1, last="IDLE"),
        highway(lanes=1, ego_lane=0),
    ],
    "roundabout": [
        busy_roundabout(),
        busy_roundabout(ego_lane=0, speed=3.2, last="SLOWER"),
        roundabout(last="LANE_LEFT"),
    ],
}


def scene_for(env: str, **kwargs) -> Scene:
    return busy_highway(**kwargs) if env == "highway" else busy_roundabout(**kwargs)


# --- every variant builds ---------------------------------------------------------------------


@pytest.mark.parametrize("variant", PROMPT_VARIANTS)
@pytest.mark.parametrize("env", ENVS)
def test_every_env_and_variant_builds(env: str, variant: str) -> None:
    prompt = build_prompt(scene_for(env, last="IDLE"), variant)
    assert isinstance(prompt, Prompt)
    assert (prompt.env, prompt.variant) == (env, variant)
    assert prompt.system and prompt.user
    assert prompt.text == prompt.system + "\n\n" + prompt.user
    assert prompt.user.endswith("\n" + FORMAT_LINE)
    assert prompt.user.splitlines()[-1] == FORMAT_LINE
    # Deterministic: the same scene gives the same text.
    assert build_prompt(scene_for(env, last="IDLE"), variant) == prompt


def test_default_variant_is_full() -> None:
    assert build_prompt(busy_highway()) == build_prompt(busy_highway(), "full")


def test_variants_match_the_wire_contract() -> None:
    described = describe_variants()
    assert list(described) == list(PROMPT_VARIANTS)
    for text in described.values():
        assert text and "\n" not in text
    described["full"] = "changed"
    assert describe_variants()["full"] != "changed"  # a copy, not the module's dict


@pytest.mark.parametrize("variant", ["", "FULL", "verbose", "no-verification"])
def test_unknown_variant_is_a_value_error_naming_it(variant: str) -> None:
    with pytest.raises(ValueError, match=re.escape(repr(variant))):
        build_prompt(busy_highway(), variant)


def test_unknown_env_is_a_value_error_naming_it() -> None:
    scene = dataclasses.replace(busy_highway(), env="parking")
    with pytest.raises(ValueError, match="'parking'"):
        build_prompt(scene)


# --- the static part is cacheable -------------------------------------------------------------


@pytest.mark.parametrize("variant", PROMPT_VARIANTS)
@pytest.mark.parametrize("env", ENVS)
def test_system_part_is_identical_for_every_scene(env: str, variant: str) -> None:
    prompts = [build_prompt(scene, variant) for scene in SCENES[env]]
    assert len({p.system for p in prompts}) == 1
    assert len({p.user for p in prompts}) == len(prompts)  # the scenes differ in the user part
    system = prompts[0].system
    for scene in SCENES[env]:
        if scene.last_action is not None:
            assert f"'{scene.last_action}'" not in system
    assert "m/s;" not in system and "Lane info" not in system


def test_full_and_no_verification_share_the_system_part() -> None:
    for env in ENVS:
        scene = scene_for(env)
        assert build_prompt(scene, "full").system == build_prompt(scene, "no_verification").system
        assert build_prompt(scene, "full").system != build_prompt(scene, "minimal").system


@pytest.mark.parametrize("env", ENVS)
def test_prompt_text_does_not_claim_to_be_claude(env: str) -> None:
    for variant in PROMPT_VARIANTS:
        assert "Claude" not in build_prompt(scene_for(env), variant).text


# --- highway: the thesis listings ---------------------------------------------------------------

LISTING_1 = [
    "You are now acting as a mature driving assistant, who can give accurate and correct advice "
    "for human drivers in complex urban driving scenarios.",
    "- You, the 'ego' car, are now driving on a highway.",
    "There are several rules you need to follow when you drive on a highway:",
    "1. Try to keep a safe distance from the car in front of you.",
    "2. DONT change lanes frequently. If you want to change lanes, double-check the safety of "
    "vehicles in the target lane.",
    "- LANE_LEFT: change to the lane on your left",
    "- IDLE: remain in the current lane at the current speed",
    "- LANE_RIGHT: change to the lane on your right",
    "- FASTER: accelerate the vehicle",
    "- SLOWER: decelerate the vehicle",
]

LISTING_3 = """Attention points:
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
   - LANE_RIGHT

Your last action was 'FASTER'. Please recommend an action for the current scenario only in \
this format:
Final decision: <final decision>"""


def test_highway_system_is_listing_1_without_claude_and_elapsed_time() -> None:
    system = build_prompt(busy_highway(last="FASTER")).system
    for sentence in LISTING_1:
        assert sentence in system
    assert "driven for" not in system  # the elapsed time is not in the wire contract
    assert "LAST time step" not in system  # the last action varies: it is in the user part
    assert "Lane-0 being the leftmost lane" in system


def test_highway_full_user_ends_with_listing_3() -> None:
    user = build_prompt(busy_highway(last="FASTER")).user
    assert user.endswith("\n\n" + LISTING_3)
    assert user.startswith("Here is the current scenario:\n")


def test_no_verification_drops_the_attention_points_only() -> None:
    full = build_prompt(busy_highway(last="FASTER"), "full").user
    bare = build_prompt(busy_highway(last="FASTER"), "no_verification").user
    assert "Attention points" not in bare
    closing = LISTING_3.split("\n\n")[-1]
    assert bare.endswith("\n\n" + closing)
    assert full == bare.replace(closing, LISTING_3.rsplit("\n\n", 1)[0] + "\n\n" + closing)


def test_minimal_is_short_and_has_numbers_actions_and_format() -> None:
    full = build_prompt(busy_highway(last="SLOWER"), "full")
    minimal = build_prompt(busy_highway(last="SLOWER"), "minimal")
    assert len(minimal.text) < len(full.text) / 2
    assert "Attention points" not in minimal.text
    assert "DONT change lanes" not in minimal.text
    for name in ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER"):
        assert name in minimal.system
    assert "Ego: Lane-2, 25.0 m/s" in minimal.user
    assert "Lane-2 (your lane): ahead 2, closest 25 m, -2.0 m/s, time gap 1.0 s" in minimal.user
    assert "Last action: SLOWER." in minimal.user


def test_highway_scene_numbers() -> None:
    user = build_prompt(busy_highway()).user
    assert "The road has 4 lanes: Lane-0 (leftmost), Lane-1, Lane-2, Lane-3 (rightmost)." in user
    assert "Ego vehicle: you are in Lane-2, driving at 25.0 m/s." in user
    assert "Lane-1 is on your left and Lane-3 is on your right." in user
    lane_2 = user.split("Lane-2 (your lane):\n")[1].split("\nLane-3")[0]
    assert lane_2 == (
        "  ahead: 2 vehicle(s), the closest 25 m ahead, relative speed -2.0 m/s, time gap 1.0 s, "
        "closing, time to collision 12.5 s\n"
        "  behind: 1 vehicle(s), the closest 15 m behind, relative speed +1.0 m/s, time gap "
        "0.6 s, closing, time to collision 15.0 s"
    )
    assert "Lane-0 (2 lanes to your left):\n  ahead: none\n  behind: none" in user
    assert "Lane-1 (on your left):\n  ahead: 1 vehicle(s), the closest 7 m ahead" in user
    # Times step by 0.1 s: 3 m at 28 m/s is a 0.1 s time gap, not "0.0 s".
    assert (
        "Lane-3 (on your right):\n  ahead: none\n  behind: 1 vehicle(s), the closest 3 m behind, "
        "relative speed +3.0 m/s, time gap 0.1 s, closing, time to collision 1.0 s"
    ) in user


def test_overlapping_vehicle_is_alongside() -> None:
    user = build_prompt(highway([(1, 2.0, 0.0)])).user
    assert "the closest is alongside you (overlapping by 3 m)" in user


def test_times_not_closing_standing_still_and_far_away() -> None:
    user = build_prompt(highway([(2, 105.0, -0.5), (2, -30.0, -1.0)])).user
    assert (
        "the closest 100 m ahead, relative speed -0.5 m/s, time gap 4.0 s, closing slowly, "
        "time to collision over 30 s" in user
    )
    assert "relative speed -1.0 m/s, time gap 1.0 s, not closing" in user
    stopped = build_prompt(highway([(2, 20.0, 0.0)], speed=0.0)).user
    assert "time gap n/a (standing still), not closing" in stopped


def test_no_negative_zero() -> None:
    scene = highway([(2, 20.0, -0.2), (1, -15.0, 0.1), (3, 5.4, -0.24)], speed=0.1)
    for variant in PROMPT_VARIANTS:
        text = build_prompt(scene, variant).text
        assert not re.search(r"(?<!\w)-0(?:\.0)?(?![.\d])", text), text


@pytest.mark.parametrize(
    ("ego_lane", "present", "absent"),
    [
        (0, "Lane-1 is on your right.", "There is no lane on your left"),
        (3, "Lane-2 is on your left.", "There is no lane on your right"),
    ],
)
def test_absent_lanes_at_the_edges(ego_lane: int, present: str, absent: str) -> None:
    prompt = build_prompt(highway(ego_lane=ego_lane))
    assert present in prompt.user and absent in prompt.user
    side = "LANE_LEFT" if ego_lane == 0 else "LANE_RIGHT"
    assert f"so {side} is not possible" in prompt.user
    assert f"Lane-{ego_lane} (your lane):" in prompt.user
    for lane in range(4):
        assert prompt.user.count(f"\nLane-{lane} (") == 1  # every lane described once
    minimal = build_prompt(highway(ego_lane=ego_lane), "minimal").user
    assert f"{'left' if ego_lane == 0 else 'right'} none (no lane)" in minimal


@pytest.mark.parametrize(
    ("y", "vy", "full", "minimal"),
    [
        (8.0, 0.0, None, None),  # on the centre line of Lane-2: settled, nothing said
        (8.7, 0.9, None, None),  # 0.7 m off, 0.9 m/s sideways: still settled
        (7.0, -1.5, "You are changing lanes from Lane-2 to Lane-1.", "; changing lanes to Lane-1."),
        (9.0, 0.5, "You are completing a lane change into Lane-2.",
         "; completing a lane change into Lane-2."),  # 1 m off the centre, moving back to it
    ],
)  # fmt: skip
def test_a_lane_change_under_way_is_said(
    y: float, vy: float, full: str | None, minimal: str | None
) -> None:
    rows = [[1.0, 100.0, y, 25.0, vy], [1.0, 30.0, 8.0 - y, -2.0, -vy]]
    scene = analyse(Observation(env="highway", kinematics=rows, lanes_count=4))
    assert scene.ego_lane == 2
    text, short = build_prompt(scene).user, build_prompt(scene, "minimal").user
    ego_line = short.splitlines()[0]
    if full is None:
        assert "You are changing lanes" not in text and "a lane change into" not in text
        assert ego_line.endswith("right Lane-3.")
    else:
        sides = "Lane-1 is on your left and Lane-3 is on your right."
        assert f"{sides}\n{full}\nLane info:" in text
        assert ego_line.endswith(f"right Lane-3{minimal}")


def test_a_vehicle_reaching_into_a_lane_is_shown_where_it_is_nearer() -> None:
    """A Lane-1 car over the line into the ego's Lane-2 (1.8 m off its centre) and a Lane-3 car
    moving across towards it are shown in Lane-2 too, where each is nearer than Lane-2's own
    closest on its side; a car on Lane-3's centre line keeping to it is not."""
    rows = [
        [1.0, 100.0, 8.0, 25.0, 0.0],
        [1.0, 20.0, -2.2, -3.0, 0.0],  # Lane-1, over the line: reaches into Lane-2
        [1.0, 40.0, 0.0, -1.0, 0.0],  # Lane-2's own leader, farther
        [1.0, -12.0, 3.0, 2.0, -1.5],  # Lane-3, moving left at 1.5 m/s
        [1.0, 60.0, 4.0, 0.0, 0.0],  # Lane-3, on its centre line
    ]
    scene = analyse(Observation(env="highway", kinematics=rows, lanes_count=4))
    lane_2 = build_prompt(scene).user.split("Lane-2 (your lane):\n")[1].split("\nLane-3")[0]
    assert lane_2.splitlines() == [
        "  ahead: 1 vehicle(s), the closest 35 m ahead, relative speed -1.0 m/s, time gap 1.4 s, "
        "closing slowly, time to collision over 30 s",
        "  ahead, reaching in from Lane-1: 15 m ahead, relative speed -3.0 m/s, time gap 0.6 s, "
        "closing, time to collision 5.0 s",
        "  behind: none",
        "  behind, reaching in from Lane-3: 7 m behind, relative speed +2.0 m/s, time gap 0.3 s, "
        "closing, time to collision 3.5 s",
    ]
    minimal = build_prompt(scene, "minimal").user
    assert (
        "Lane-2 (your lane): ahead 1, closest 35 m, -1.0 m/s, time gap 1.4 s, TTC over 30 s; "
        "ahead reaching in from Lane-1: 15 m, -3.0 m/s, time gap 0.6 s, TTC 5.0 s; behind none; "
        "behind reaching in from Lane-3: 7 m, +2.0 m/s, time gap 0.3 s, TTC 3.5 s"
    ) in minimal
    assert minimal.count("reaching in") == 2  # not the Lane-3 car keeping to its lane
    # Nearer than the lane's own closest only: with Lane-2's leader at 10 m, nothing is added.
    rows[2][1] = 12.0
    closer = build_prompt(analyse(Observation(env="highway", kinematics=rows))).user
    assert "ahead, reaching in" not in closer


def test_single_lane_road() -> None:
    user = build_prompt(highway(lanes=1, ego_lane=0)).user
    assert "The road has 1 lane: Lane-0." in user
    assert "no lane on your left or on your right" in user


@pytest.mark.parametrize("env", ENVS)
@pytest.mark.parametrize("last", ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER", None])
def test_last_action_appears_in_the_user_part(env: str, last: str | None) -> None:
    for variant in PROMPT_VARIANTS:
        prompt = build_prompt(scene_for(env, last=last), variant)
        if last is None:
            assert "first decision" in prompt.user
        elif variant == "minimal":
            assert f"Last action: {last}." in prompt.user
        else:
            assert f"Your last action was '{last}'." in prompt.user
        assert "first decision" not in prompt.system


# --- roundabout ----------------------------------------------------------------------------------


def test_roundabout_full_prompt() -> None:
    prompt = build_prompt(busy_roundabout(last="FASTER"))
    for sentence in [
        "You are now acting as a mature driving assistant, who can give accurate and correct "
        "advice for human drivers in complex urban driving scenarios.",
        "approaching a roundabout with flowing traffic. Ego must handle lane changes and "
        "longitudinal control to pass the roundabout as fast as possible while avoiding "
        "collisions.",
        "1. Maintain a safe distance from the car ahead.\n"
        "2. Avoid frequent lane changes; double-check before switching lanes.\n"
        "3. On a roundabout, complete half a circle before continuing forward.",
    ]:
        assert sentence in prompt.system
    assert prompt.user.startswith(
        "Here is the current scenario:\n"
        "There are 2 lanes on the roundabout: Lane-0 (inner), Lane-1 (outer).\n"
        "Ego vehicle:\n    Current lane: Lane-1 (outer)\n    Current speed: 8.0 m/s\n"
        "Lane info:\n"
        "    Lane-0: 1 vehicle(s) ahead, closest 13 m away, closing in at 2.0 m/s. "
        "No vehicles behind.\n"
        "    Lane-1: 1 vehicle(s) ahead, closest 25 m away. 1 vehicle(s) behind, closest 10 m "
        "away, closing in at 2.0 m/s.\n"
    )
    assert prompt.user.endswith(
        "Attention points:\n"
        "1. Safety is the main priority; avoid collisions at all costs.\n"
        "2. When merging into the roundabout, check for traffic and slow down if necessary.\n"
        "3. Avoid excessive idling. Make efficient decisions unless safety is compromised.\n"
        "4. Always verify the safety of your decision. If unsafe, redo the decision process.\n"
        "5. Choose one from: IDLE, SLOWER, FASTER, LANE_LEFT, LANE_RIGHT.\n\n"
        "Your last action was 'FASTER'. Recommend action only as:\n"
        "Final decision: <final decision>"
    )


def test_roundabout_empty_ring_and_no_verification() -> None:
    user = build_prompt(roundabout(ego_lane=0), "no_verification").user
    assert "    Lane-0: No vehicles ahead. No vehicles behind." in user
    assert "Current lane: Lane-0 (inner)" in user
    assert "Attention points" not in user
    assert user.endswith("Recommend action only as:\n" + FORMAT_LINE)


# --- rounding and prompt ids ----------------------------------------------------------------------


def test_near_identical_scenes_share_text_and_id_while_3_m_does_not() -> None:
    base = highway([(2, 30.0, -2.0), (2, -20.0, 1.0), (1, 40.0, 0.0)], speed=25.0)
    nudged = highway([(2, 30.2, -2.1), (2, -20.2, 1.1), (1, 39.8, 0.1)], speed=25.1)
    moved = highway([(2, 33.0, -2.0), (2, -20.0, 1.0), (1, 40.0, 0.0)], speed=25.0)
    for variant in PROMPT_VARIANTS:
        a, b, c = (build_prompt(s, variant) for s in (base, nudged, moved))
        assert a.text == b.text
        assert prompt_id("m", a) == prompt_id("m", b)
        assert a.text != c.text
        assert prompt_id("m", a) != prompt_id("m", c)
    ring = roundabout([(0, 12.0, -4.0, -2.0, 0.0)])
    ring_nudged = roundabout([(0, 12.2, -4.1, -2.1, 0.0)], speed=8.1)
    ring_moved = roundabout([(0, 15.0, -4.0, -2.0, 0.0)])
    assert build_prompt(ring).text == build_prompt(ring_nudged).text
    assert build_prompt(ring).text != build_prompt(ring_moved).text


_others = st.lists(
    st.tuples(st.integers(0, 3), st.integers(-80, 80), st.integers(-16, 16)),
    max_size=14,
).filter(
    # Away from zero (ahead stays ahead) and one vehicle per spot (the leader stays the leader).
    lambda vs: (
        all(dx != 0 for _, dx, _ in vs) and len({(lane, dx) for lane, dx, _ in vs}) == len(vs)
    )
)


@settings(max_examples=200, deadline=None)
@given(
    others=_others,
    ego_lane=st.integers(0, 3),
    half_speed=st.integers(10, 70),
    jitter=st.lists(st.floats(-0.2, 0.2), min_size=46, max_size=46),
)
def test_jitter_within_the_rounding_grid_never_changes_the_text(
    others: list[tuple[int, int, int]], ego_lane: int, half_speed: int, jitter: list[float]
) -> None:
    """Gaps on whole metres and speeds on the 0.5 m/s grid, moved by under ±0.25, print alike."""
    speed = half_speed / 2
    exact = [(lane, float(dx), dv / 2) for lane, dx, dv in others]  # gaps |dx| - 5 m, whole
    jittered = [
        (lane, dx + jitter[2 * i], dv + jitter[2 * i + 1]) for i, (lane, dx, dv) in enumerate(exact)
    ]
    a = highway(exact, ego_lane=ego_lane, speed=speed)
    b = highway(jittered, ego_lane=ego_lane, speed=speed + jitter[-1], dy=jitter[-2] * 5)
    for variant in PROMPT_VARIANTS:
        assert build_prompt(a, variant).text == build_prompt(b, variant).text


def test_prompt_id_depends_on_model_variant_and_text() -> None:
    scene = busy_highway()
    full = build_prompt(scene, "full")
    pid = prompt_id("claude-x", full)
    assert re.fullmatch(r"sha256:[0-9a-f]{64}", pid)
    assert pid == prompt_id("claude-x", build_prompt(busy_highway(), "full"))
    assert pid != prompt_id("phi3", full)
    assert pid != prompt_id("claude-x", build_prompt(scene, "no_verification"))
    assert pid != prompt_id("claude-x", build_prompt(busy_highway(last="IDLE"), "full"))
    # Same variant and text under a different variant label: the variant is hashed too.
    relabelled = dataclasses.replace(full, variant="minimal")
    assert prompt_id("claude-x", relabelled) != pid


def test_prompt_id_separators_are_unambiguous() -> None:
    a = Prompt("highway", "full", "s", "u")
    b = Prompt("highway", "ull", "s", "u")
    c = Prompt("highway", "", "s", "u")
    assert prompt_id("modelf", b) != prompt_id("model", a)
    assert prompt_id("model", c) != prompt_id("mode", dataclasses.replace(c, variant="l"))


# --- the cut-in sweep against its first, plain form -------------------------------------------


def _reaching_in_reference(scene: Scene) -> dict:
    """prompts.highway._reaching_in as first written (builtin min and max, no fast path): the
    rewritten one must find the same vehicles for every scene."""
    import math

    from oracle_service.contract.schemas import LANE_WIDTH
    from oracle_service.domain.scene import (
        CORRIDOR_HALF_WIDTH,
        LATERAL_LOOKAHEAD,
        VEHICLE_LENGTH,
    )

    ego_y = scene.ego_position[1]
    ego_vy = scene.ego_speed * math.sin(scene.ego_heading)
    nearest: dict = {}
    for v in scene.vehicles:
        y0 = ego_y + v.dy
        y1 = y0 + (ego_vy + v.dvy) * LATERAL_LOOKAHEAD
        first = max(math.ceil((min(y0, y1) - CORRIDOR_HALF_WIDTH) / LANE_WIDTH), 0)
        last = min(
            math.floor((max(y0, y1) + CORRIDOR_HALF_WIDTH) / LANE_WIDTH), scene.lanes_count - 1
        )
        side = "ahead" if v.dx >= 0.0 else "behind"
        for lane in range(first, last + 1):
            if lane == v.lane:
                continue
            best = nearest.get((lane, side))
            if best is None or abs(v.dx) < abs(best.dx):
                nearest[(lane, side)] = v
    shown = {}
    for (lane, side), v in nearest.items():
        view = scene.lanes[lane]
        own = view.leader if side == "ahead" else view.follower
        if own is None or abs(v.dx) - VEHICLE_LENGTH < own.gap:
            shown[(lane, side)] = v
    return shown


_vehicle = st.tuples(
    st.floats(-80.0, 80.0),  # dx [m]
    st.floats(-2.2, 2.2),  # off its lane's centre [m]
    st.floats(-10.0, 10.0),  # dvx [m/s]
    st.one_of(st.just(0.0), st.floats(-4.0, 4.0)),  # dvy [m/s]: most keep their lane
)


@settings(max_examples=400, deadline=None)
@given(
    lanes=st.integers(1, 5),
    data=st.data(),
    others=st.lists(st.tuples(st.integers(0, 4), _vehicle), max_size=14),
    heading=st.one_of(st.just(0.0), st.floats(-0.3, 0.3)),
)
def test_the_cut_in_sweep_finds_what_its_plain_form_finds(lanes, data, others, heading) -> None:
    import math

    from oracle_service.domain.prompts.highway import _reaching_in

    ego_lane = data.draw(st.integers(0, lanes - 1))
    ego_offset = data.draw(st.floats(-1.5, 1.5))
    speed = data.draw(st.floats(0.0, 35.0))
    ego_y = 4.0 * ego_lane + ego_offset
    rows = [[1.0, 100.0, ego_y, speed * math.cos(heading), speed * math.sin(heading)]]
    for lane, (dx, off, dvx, dvy) in others:
        lane = min(lane, lanes - 1)
        rows.append([1.0, dx, 4.0 * lane + off - ego_y, dvx, dvy])
    scene = analyse(Observation(env="highway", kinematics=rows, lanes_count=lanes))
    assert _reaching_in(scene) == _reaching_in_reference(scene)
