"""trainer.study.shield_effect: evaluate outputs tagged as study rows, and the table of both
shield states, checked against figures worked out by hand."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from trainer.study import shield_effect
from trainer.study.collect import EPISODE_COLUMNS, write_csv

EVAL_COLUMNS = (
    "policy", "member", "seed", "decisions", "driving_s", "env_return", "crashed", "mean_speed",
    "lane_changes", "speed_flips", "agreed", "shield_interventions", "video", "success",
    "agreement", "lane_changes_per_min", "flips_per_min", "actions",
)  # fmt: skip
EPISODES = (100, 101, 102, 103)


def _eval_row(policy: str, member: str, seed: int, crashed: bool, speed: float, replaced: int):
    return {
        "policy": policy, "member": member, "seed": seed, "decisions": 10, "driving_s": 10.0,
        "env_return": 5.0, "crashed": crashed, "mean_speed": speed, "lane_changes": 0,
        "speed_flips": 0, "agreed": 5, "shield_interventions": replaced, "video": "",
        "success": not crashed, "agreement": 0.5, "lane_changes_per_min": 0.0,
        "flips_per_min": 0.0, "actions": "IDLE",
    }  # fmt: skip


def _write_eval(folder: Path, rows: list[dict]) -> Path:
    folder.mkdir(parents=True)
    with (folder / "episodes.csv").open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=EVAL_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return folder


def _study_row(arm: str, seed, episode: int, crashed: bool, speed: float) -> dict:
    run = "reference-llm" if seed == "" else f"highway-{arm.replace('+', '-')}-s{seed}"
    return {
        "env": "highway", "setting": "val-dilu", "shield": False, "arm": arm, "seed": seed,
        "run": run, "episode_seed": episode, "decisions": 10, "driving_s": 10.0,
        "env_return": 5.0, "success": not crashed, "crashed": crashed, "mean_speed": speed,
        "lane_changes": 0, "lane_changes_per_min": 0.0, "speed_flips": 0, "flips_per_min": 0.0,
        "agreed": 5, "agreement": 0.5, "shield_interventions": 0, "actions": "IDLE",
        "success_at_speed": "",
    }  # fmt: skip


@pytest.fixture
def episodes(tmp_path: Path) -> Path:
    """Unshielded rows as a study wrote them (plus a row of another setting), and a shielded
    evaluation of the same runs on the same episodes."""
    study = [_study_row("llm", "", e, False, 20.0) for e in EPISODES]
    # rl+x s0: crashes on 100 and 101, fast on the others; s1: never crashes, slow on 103
    study += [_study_row("rl+x", 0, e, e in (100, 101), 20.0) for e in EPISODES]
    study += [_study_row("rl+x", 1, e, False, 10.0 if e == 103 else 19.0) for e in EPISODES]
    other = _study_row("rl+x", 0, 100, False, 20.0) | {"setting": "dilu"}
    study_csv = write_csv([*study, other], tmp_path / "study.csv", EPISODE_COLUMNS)
    # shielded: the teacher at 10 m/s (so the bar is 9 m/s), rl+x s0 crashes on 100 only
    teacher = [_eval_row("llm", "oracle", e, False, 10.0, 0) for e in EPISODES]
    runs = [_eval_row("rl+x", "highway-rl-x-s0", e, e == 100, 20.0, 2) for e in EPISODES]
    runs += [_eval_row("rl+x", "highway-rl-x-s1", e, False, 10.0, 1) for e in EPISODES]
    folder = _write_eval(tmp_path / "eval" / "x", teacher + runs)
    out = tmp_path / "tagged.csv"
    code = shield_effect.main(
        ["tag", str(folder), "--setting", "val-dilu", "--shield", "--with", str(study_csv),
         "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    return out


def test_tag_keeps_the_study_rows_of_the_setting_and_tags_the_evaluation(episodes: Path) -> None:
    rows = shield_effect.read_rows(episodes)
    assert len(rows) == 12 + 12  # the other setting's row is left out
    shielded = [r for r in rows if r["shield"] == "True"]
    assert {(r["arm"], r["seed"]) for r in shielded} == {("llm", ""), ("rl+x", "0"), ("rl+x", "1")}
    assert {r["episode_seed"] for r in shielded} == {str(e) for e in EPISODES}
    assert all(r["setting"] == "val-dilu" and r["env"] == "highway" for r in rows)


def test_the_table_of_both_shield_states(episodes: Path, tmp_path: Path) -> None:
    figures = shield_effect.effect(shield_effect.read_rows(episodes), "val-dilu")
    assert figures["teacher_speed"] == {False: 20.0, True: 10.0}
    off, on = figures["arms"]["rl+x"][False], figures["arms"]["rl+x"][True]
    # off: bar 18 m/s; s0 succeeds at speed on 102, 103 (2/4); s1 on 100-102 (3/4)
    assert off["success_at_speed"].per_seed == {0: 0.5, 1: 0.75}
    # on: bar 9 m/s; s0 on 101-103 (3/4), s1 on all four
    assert on["success_at_speed"].per_seed == {0: 0.75, 1: 1.0}
    assert off["success"].interval.point == pytest.approx((0.5 + 1.0) / 2)
    assert on["success"].interval.point == pytest.approx((0.75 + 1.0) / 2)
    assert figures["arms"]["rl+x"]["difference"].point == pytest.approx(0.125)
    assert on["per_decision"] == pytest.approx((4 * 2 + 4 * 1) / 80)
    assert off["per_decision"] == 0.0
    assert shield_effect.ranking(figures, True) == ["rl+x"]

    prefix = tmp_path / "out" / "shield"
    assert shield_effect.main(["table", str(episodes), "--setting", "val-dilu",
                               "--out", str(prefix)]) == 0  # fmt: skip
    text = prefix.with_suffix(".md").read_text(encoding="utf-8")
    assert "| rl+x | 50% / 75% | 75% / 100% |" in text
    assert "teacher: 20.00 m/s off, 10.00 m/s on" in text
    with prefix.with_suffix(".csv").open(newline="", encoding="utf-8") as f:
        rows = {(r["arm"], r["shield"]): r for r in csv.DictReader(f)}
    assert float(rows[("rl+x", "True")]["success_at_speed"]) == pytest.approx(0.875)


def test_a_run_without_a_seed_in_its_name_is_refused(tmp_path: Path) -> None:
    folder = _write_eval(tmp_path / "e", [_eval_row("rl+x", "my-run", 100, False, 1.0, 0)])
    with pytest.raises(ValueError, match="'my-run' has no training seed"):
        shield_effect.tag([folder], env="highway", setting="val-dilu", shield=True)


def test_a_shield_state_without_the_teacher_is_refused(tmp_path: Path, capsys) -> None:
    rows = [_study_row("llm", "", 100, False, 20.0), _study_row("rl+x", 0, 100, False, 20.0)]
    rows.append(_study_row("rl+x", 0, 100, False, 20.0) | {"shield": True})
    path = write_csv(rows, tmp_path / "e.csv", EPISODE_COLUMNS)
    assert shield_effect.main(["table", str(path), "--setting", "val-dilu"]) == 2
    assert "shield on: no rows of the teacher ('llm')" in capsys.readouterr().err


def test_a_folder_that_is_not_an_evaluation_is_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"no episodes\.csv"):
        shield_effect.tag([tmp_path], env="highway", setting="val-dilu", shield=True)
