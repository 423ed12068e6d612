"""trainer.study.composite: success at speed, against the teacher's speed on the same episodes."""

from __future__ import annotations

import csv
import io

import pytest

from trainer.study.composite import (
    METRIC,
    SPEED_RATIO,
    SUCCESS_AT_SPEED,
    mark_success_at_speed,
    teacher_mean_speeds,
)
from trainer.study.stats import arm_stats

# The teacher drives 20 and 30 m/s on the two episodes of `train` (mean 25, threshold 22.5)
# and 10 on the one of `dilu` (threshold 9).
CSV_TEXT = """env,setting,arm,seed,run,episode_seed,crashed,success,mean_speed
highway,train,llm,,highway-llm,1000000,False,True,20.0
highway,train,llm,,highway-llm,1000001,False,True,30.0
highway,train,rl,0,highway-rl-s0,1000000,False,True,22.5
highway,train,rl,0,highway-rl-s0,1000001,False,True,22.4
highway,train,rl,1,highway-rl-s1,1000000,True,False,29.0
highway,train,rl,1,highway-rl-s1,1000001,False,True,5.0
highway,dilu,llm,,highway-llm,1100000,False,True,10.0
highway,dilu,rl,0,highway-rl-s0,1100000,False,True,9.5
"""


def csv_rows():
    return list(csv.DictReader(io.StringIO(CSV_TEXT)))


def test_the_declared_definition():
    assert SPEED_RATIO == 0.9
    assert METRIC == ("success at speed [0-1]", True)


def test_teacher_mean_speed_is_the_mean_of_its_episodes_mean_speeds_per_setting():
    reference = [row for row in csv_rows() if row["arm"] == "llm"]
    assert teacher_mean_speeds(reference) == {("highway", "train"): 25.0, ("highway", "dilu"): 10.0}


def test_an_episode_succeeds_at_speed_without_collision_at_0_9_of_the_teachers_speed():
    rows = csv_rows()
    marked = mark_success_at_speed(rows)
    assert [m[SUCCESS_AT_SPEED] for m in marked] == [
        0,  # the teacher itself at 20 m/s, below 0.9 x its own mean 25
        1,  # 30 >= 22.5
        1,  # exactly at the threshold
        0,  # 22.4: no collision, but too slow
        0,  # fast enough, but crashed
        0,  # the crawl: no collision at 5 m/s
        1,  # dilu: the teacher at its own mean, 10 >= 9
        1,  # dilu: 9.5 >= 0.9 x 10
    ]
    assert all(m[SUCCESS_AT_SPEED] in (0, 1) for m in marked)
    assert [{k: v for k, v in m.items() if k != SUCCESS_AT_SPEED} for m in marked] == rows
    assert SUCCESS_AT_SPEED not in rows[0]  # copies: the input rows are left as they were


def test_the_composite_feeds_the_arm_statistics():
    marked = [m for m in mark_success_at_speed(csv_rows()) if m["setting"] == "train"]
    by_arm = {s.arm: s for s in arm_stats(marked, SUCCESS_AT_SPEED, reps=200)}
    assert by_arm["rl"].per_seed == {0: 0.5, 1: 0.0}
    assert by_arm["llm"].interval.point == 0.5


def test_the_reference_can_be_given_apart_and_python_values_are_read():
    policy = [
        {"env": "e", "setting": "s", "arm": "rl", "seed": 0, "episode_seed": 7,
         "crashed": False, "mean_speed": 18.0},
        {"env": "e", "setting": "s", "arm": "rl", "seed": 0, "episode_seed": 8,
         "crashed": True, "mean_speed": 25.0},
    ]  # fmt: skip
    teacher = [
        {"env": "e", "setting": "s", "arm": "heuristic", "seed": None, "episode_seed": "7",
         "crashed": "False", "mean_speed": "20"},
        {"env": "e", "setting": "s", "arm": "heuristic", "seed": None, "episode_seed": "8",
         "crashed": "False", "mean_speed": "20"},
    ]  # fmt: skip
    marked = mark_success_at_speed(policy, teacher)
    assert [m[SUCCESS_AT_SPEED] for m in marked] == [1, 0]
    assert [m[SUCCESS_AT_SPEED] for m in mark_success_at_speed(policy, teacher, ratio=1.0)] == [
        0,
        0,
    ]


def test_runs_not_on_the_reference_episodes_are_refused():
    rows = csv_rows()
    missing = [
        r for r in rows if not (r["run"] == "highway-rl-s1" and r["episode_seed"] == "1000001")
    ]
    with pytest.raises(ValueError, match=r"'rl' seed 1 .* lacks \['1000001'\]"):
        mark_success_at_speed(missing)
    other = [*rows, {**rows[2], "episode_seed": "1000009"}]
    with pytest.raises(ValueError, match=r"has \['1000009'\]"):
        mark_success_at_speed(other)
    roundabout = [*rows, {**rows[2], "env": "roundabout"}]
    with pytest.raises(ValueError, match="no reference episodes of arm 'llm'"):
        mark_success_at_speed(roundabout)
    with pytest.raises(ValueError, match="episode seed 1000000 twice"):
        mark_success_at_speed([*rows, rows[2]])
    with pytest.raises(ValueError, match="reference has episode seed 1000000 twice"):
        mark_success_at_speed(rows, [rows[0], rows[0]])


def test_missing_values_are_refused_not_guessed():
    rows = csv_rows()
    with pytest.raises(ValueError, match="has no mean_speed"):
        mark_success_at_speed([*rows[:2], {**rows[2], "mean_speed": ""}, *rows[3:]])
    with pytest.raises(ValueError, match="has no crashed"):
        mark_success_at_speed([{**rows[0], "crashed": ""}, *rows[1:]])
    with pytest.raises(KeyError, match="'crashed'"):
        mark_success_at_speed([{k: v for k, v in rows[0].items() if k != "crashed"}], rows[:2])
    with pytest.raises(ValueError, match="ratio"):
        mark_success_at_speed(rows, ratio=0.0)
