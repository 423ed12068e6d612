"""``benchmarks.prompt_teacher``: diagnosing disagreements, the episode records, the report."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from benchmarks.prompt_teacher import __main__ as bench
from benchmarks.prompt_teacher.diagnose import (
    KINDS,
    kind,
    nearest_only,
    round_numbers,
    settle_ego,
    snap_others,
)
from benchmarks.prompt_teacher.driving import Episode, env_config, summarize
from benchmarks.prompt_teacher.states import DEFAULT_OUT
from oracle_service.contract.schemas import Observation

# The ego mid lane change (y 5.1 in Lane-1, moving left), a Lane-2 car straddling towards Lane-1,
# two cars ahead in Lane-1.
BODY = {
    "env": "highway",
    "kinematics": [
        [1.0, 100.0, 5.1, 24.0, -1.2],
        [1.0, 20.0, 1.0, -1.0, 0.5],
        [1.0, 30.3, -1.1, -2.2, 1.2],
        [1.0, 55.0, -1.1, -6.0, 1.2],
        [1.0, -25.0, 2.9, 1.3, 1.2],
    ],
    "lanes_count": 3,
}


def absolute(body: dict, i: int) -> tuple[float, float]:
    """Row ``i``'s absolute (y, vy)."""
    ego, row = body["kinematics"][0], body["kinematics"][i]
    return (ego[2] + row[2], ego[4] + row[4]) if i else (ego[2], ego[4])


def test_settling_the_ego_keeps_the_others_where_they_are() -> None:
    out = settle_ego(BODY)
    assert absolute(out, 0) == (4.0, 0.0)
    assert out["kinematics"][0][3] == pytest.approx(math.hypot(24.0, -1.2))
    for i in range(1, 5):
        assert absolute(out, i) == pytest.approx(absolute(BODY, i))
    assert BODY["kinematics"][0][2] == 5.1  # the input is left alone


def test_snapping_puts_every_other_vehicle_on_its_centre_line() -> None:
    out = snap_others(BODY)
    Observation.model_validate(out)
    for i in range(1, 5):
        y, vy = absolute(out, i)
        assert y % 4.0 == pytest.approx(0.0) and vy == pytest.approx(0.0)


def test_nearest_only_keeps_one_vehicle_per_lane_and_side() -> None:
    out = nearest_only(snap_others(BODY))
    kept = [row[1] for row in out["kinematics"][1:] if row[0] == 1.0]
    assert sorted(kept) == [-25.0, 20.0, 30.3]  # Lane-1's second car ahead (55 m) is gone


def test_rounding_gives_the_prompts_numbers() -> None:
    out = round_numbers(BODY)
    assert out["kinematics"][0][3] == round(math.hypot(24.0, -1.2) * 2) / 2
    assert out["kinematics"][2][1] == 30.0 and out["kinematics"][2][3] == -2.0  # gap 25 m


def test_kind_names_a_known_kind() -> None:
    assert {kind(BODY, action) for action in ("IDLE", "SLOWER", "LANE_LEFT")} <= set(KINDS)
    assert kind(BODY, "LANE_RIGHT") == "rules"  # into Lane-2 mid change: no removal explains it


def test_summarize_counts_success_speed_and_lane_changes() -> None:
    episodes = [
        Episode("train", "heuristic", 0, False, 30, 30 * 20.0, 2),
        Episode("train", "heuristic", 1, True, 10, 10 * 26.0, 0),
    ]
    summary = summarize(episodes)
    assert (summary["success_rate"], summary["crashed_seeds"]) == (0.5, [1])
    assert summary["mean_speed"] == pytest.approx((600.0 + 260.0) / 40)
    assert summary["lane_changes_per_min"] == pytest.approx(2 / (40 / 60))
    with pytest.raises(ValueError, match="no episodes"):
        summarize([])
    with pytest.raises(ValueError, match="'motorway'"):
        env_config("motorway")


def test_episodes_recorded_are_skipped_and_reported(tmp_path: Path, monkeypatch) -> None:
    """A rerun finds its episodes in the record and runs none of them again."""
    record = tmp_path / "episodes.jsonl"
    visited = {
        p: {"states": 3, "agree": 2, "confusion": {"IDLE->FASTER": 1}, "kinds": {}}
        for p in bench.PROFILES
    }
    lines = [
        Episode("train", "heuristic", seed, seed == 1, 3, 60.0, 1, visited, {}) for seed in (0, 1)
    ]
    record.write_text("".join(json.dumps(dataclasses.asdict(e)) + "\n" for e in lines))
    monkeypatch.setattr(bench, "save_result", lambda *a, **k: None)

    def no_driving(*args, **kwargs):
        raise AssertionError("a recorded episode ran again")

    monkeypatch.setattr(bench.Road, "episode", no_driving)
    args = bench.parse_args(
        ["--states-from", str(DEFAULT_OUT), "--episodes", "2", "--settings", "train",
         "--drivers", "heuristic", "--record", str(record), "--json", str(tmp_path / "r.json")]
    )  # fmt: skip
    done = bench.load(args.record)
    assert bench.drive_all(args, done) == {}
    (row,) = bench.driving_report(args, done)
    assert (row["episodes"], row["success_rate"], row["crashed_seeds"]) == (2, 0.5, [1])
    assert row["visited"]["careful"]["match_rate"] == pytest.approx(4 / 6)
    assert row["visited"]["careful"]["confusion"] == {"IDLE->FASTER": 2}


def test_an_episode_a_crash_cut_short_is_driven_again_and_its_line_rewritten(
    tmp_path: Path, monkeypatch
) -> None:
    """The record is :mod:`benchmarks._record`'s: a last line cut short by a crash is dropped
    on reading, its episode driven again and appended in place of the cut line."""
    record = tmp_path / "episodes.jsonl"
    visited = {p: {"states": 3, "agree": 3, "confusion": {}, "kinds": {}} for p in bench.PROFILES}
    first = Episode("train", "heuristic", 0, False, 3, 60.0, 1, visited, {})
    record.write_text(json.dumps(dataclasses.asdict(first)) + "\n" + '{"setting": "train", "dr')
    driven: list[int] = []

    class Road:  # no simulator: the episode is made up, the record is what is tested
        def __init__(self, setting: str) -> None:
            self.setting = setting

        def episode(self, label, driver, seed, visit) -> Episode:
            driven.append(seed)
            return Episode(self.setting, label, seed, True, 3, 30.0, 0)

        def close(self) -> None:
            pass

    monkeypatch.setattr(bench, "Road", Road)
    args = bench.parse_args(
        ["--states-from", str(DEFAULT_OUT), "--episodes", "2", "--settings", "train",
         "--drivers", "heuristic", "--record", str(record)]
    )  # fmt: skip
    bench.drive_all(args, bench.load(args.record))
    assert driven == [1]  # seed 0 was recorded whole; seed 1's line was cut short
    assert [json.loads(line)["seed"] for line in record.read_text().splitlines()] == [0, 1]
    (row,) = bench.driving_report(args, bench.load(record))
    assert (row["episodes"], row["crashed_seeds"]) == (2, [1])


def test_unknown_driver_or_setting_is_refused(capsys) -> None:
    for argv in (["--drivers", "reckless"], ["--settings", "motorway"]):
        with pytest.raises(SystemExit):
            bench.parse_args(argv)
        assert "choose from" in capsys.readouterr().err
