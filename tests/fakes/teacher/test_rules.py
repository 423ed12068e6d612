"""The teacher's profiles against the heuristic on the LLM benchmark's own training states.

The states are ``tests/fakes/teacher/training_states.json``, written by
``python -m benchmarks.prompt_teacher.states`` from ``bootstrap_rows(400, seed=0)`` (then in
``benchmarks.llm_calls.phases``, now ``benchmarks.async_teacher.states``, the same recipe): the
states the benchmark's bootstrap labels.
"""

from __future__ import annotations

import ast
import dataclasses
from collections import Counter
from pathlib import Path

import pytest

from benchmarks.prompt_teacher.states import DEFAULT_OUT, read
from fakes.teacher import ASSERTIVE, CAREFUL, PromptTeacher
from fakes.teacher import scene as teacher_scene
from oracle_service.contract.schemas import ACTION_NAMES, Observation
from oracle_service.domain.heuristic import HIGHWAY, ROUNDABOUT, decide
from oracle_service.domain.prompts import build_prompt
from oracle_service.domain.scene import analyse
from tests.conftest import highway_obs

TEACHER_DIR = Path(__file__).resolve().parents[3] / "fakes" / "teacher"
# Measured on the 400 states: careful matched the heuristic on 397 (99.25 %; 391 with the prompt
# before it said when the ego is mid lane change, 392 before it showed vehicles reaching into a
# lane), assertive disagreed on 66 (16.5 %). The bars leave room for a few states, not for a
# different driver.
CAREFUL_MIN_MATCH = 0.98
ASSERTIVE_DISAGREEMENT = (0.10, 0.40)


@pytest.fixture(scope="module")
def states() -> list[tuple[str, str]]:
    """``(heuristic action, full prompt user text)`` of every fixture state."""
    out = []
    for body in read(DEFAULT_OUT):
        scene = analyse(Observation.model_validate(body))
        out.append((decide(scene).action.name, build_prompt(scene, "full").user))
    return out


def rate_of_agreement(teacher: PromptTeacher, states: list[tuple[str, str]]) -> float:
    return sum(teacher.decide(user).action == said for said, user in states) / len(states)


def test_fixture_is_the_benchmarks_training_states(states: list[tuple[str, str]]) -> None:
    header = DEFAULT_OUT.read_text().splitlines()[0]
    assert "bootstrap_rows(400, seed=0)" in header
    assert len(states) == 400
    # Mixed driving: every action is the heuristic's answer somewhere, not one action mostly.
    counts = Counter(said for said, _ in states)
    assert len(counts) == 5 and max(counts.values()) < 0.7 * len(states)


def test_careful_uses_the_heuristics_thresholds() -> None:
    for mine, theirs in ((CAREFUL.highway, HIGHWAY), (CAREFUL.roundabout, ROUNDABOUT)):
        shared = {f.name for f in dataclasses.fields(mine)} & {
            f.name for f in dataclasses.fields(theirs)
        }
        assert len(shared) >= 5
        assert {n: getattr(mine, n) for n in shared} == {n: getattr(theirs, n) for n in shared}


def test_careful_matches_the_heuristic(states: list[tuple[str, str]]) -> None:
    rate = rate_of_agreement(PromptTeacher("careful"), states)
    assert rate >= CAREFUL_MIN_MATCH, f"careful matched the heuristic on {rate:.1%} only"


def test_assertive_disagrees_with_the_heuristic(states: list[tuple[str, str]]) -> None:
    """The frozen assertive profile: its answers are not the heuristic's on at least 10 % of
    the benchmark's training states, and not on so many that it is another task."""
    rate = 1.0 - rate_of_agreement(PromptTeacher("assertive"), states)
    low, high = ASSERTIVE_DISAGREEMENT
    assert low <= rate <= high, f"assertive disagreed with the heuristic on {rate:.1%}"


def test_assertive_is_bolder_than_careful_in_every_threshold_it_changes() -> None:
    careful, bold = CAREFUL.highway, ASSERTIVE.highway
    changed = [f.name for f in dataclasses.fields(careful) if getattr(careful, f.name) !=
               getattr(bold, f.name)]  # fmt: skip
    assert changed
    higher_is_bolder = {"cruise_speed", "max_closing", "follower_brake"}
    for name in changed:
        mine, theirs = getattr(bold, name), getattr(careful, name)
        assert (mine > theirs) if name in higher_is_bolder else (mine < theirs), name


def test_teachers_differ_where_the_gap_is_short() -> None:
    """One lane, a leader 27 m ahead 1 m/s slower, the ego at 25 m/s: under the careful time gap
    (0.8 s) the ego must slow down, under the assertive one (0.6 s) it may keep its speed."""
    body = highway_obs(ego_y=0.0, lanes_count=1, others=[[1.0, 32.0, 0.0, -1.0, 0.0]])
    user = build_prompt(analyse(Observation.model_validate(body))).user
    assert PromptTeacher("careful").decide(user).action == "SLOWER"
    assert PromptTeacher("assertive").decide(user).action == "IDLE"


def test_the_teacher_reads_text_only() -> None:
    """No module of fakes.teacher imports anything of the project (the oracle's scene analysis,
    heuristic and prompts included): it knows the prompt's text and nothing else. Its action
    names are its own copy of the wire contract's."""
    for path in sorted(TEACHER_DIR.glob("*.py")):
        tree = ast.parse(path.read_text())
        imported = {
            node.module or ""
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom)
        } | {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import)
             for alias in node.names}  # fmt: skip
        project = {m for m in imported if m.split(".")[0] in {"oracle_service", "benchmarks",
                                                              "trainer", "surrogate"}}  # fmt: skip
        assert not project, f"{path.name} imports {sorted(project)}"
    assert teacher_scene.ACTION_NAMES == ACTION_NAMES
