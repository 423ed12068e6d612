"""The later phases of a study run on a study directory that was trained elsewhere: from
another checkout, moved, or given as another ``--out`` (issue 26's teaching study trains from a
pinned worktree; its validate, choose, confirm, evaluate and report phases run from a newer
one)."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from oracle_service.contract.schemas import LinkPrice
from trainer.evaluation.report import write_csv, write_episodes_csv
from trainer.evaluation.results import EpisodeResult, summarize
from trainer.study import collect
from trainer.study.cost import PromptTokens, TeacherModel
from trainer.study.evaluations import eval_done
from trainer.study.runner import Layout, check_same_config
from trainer.study.sections import target_lines
from trainer.study.spec import StudyError, load, resolve
from trainer.study.stats import ratio_of_sums

ROOT = Path(__file__).resolve().parents[2]
TEACHING = ROOT / "studies" / "teaching.toml"


def _started(layout: Layout, run, **changes) -> Path:
    """``run``'s directory in ``layout`` with the config.json its trainer wrote there."""
    folder = layout.run_dir(run)
    folder.mkdir(parents=True)
    config = {**run.config(folder, "http://127.0.0.1:1").to_dict(), **changes}
    (folder / "config.json").write_text(json.dumps(config, default=str))
    return folder


def test_a_moved_study_directory_is_the_same_runs(tmp_path):
    """The confirm phase checks every run of the grid: a screening run trained under a relative
    ``--out`` (``runs/studies/teaching``) and then read under another path is not a changed run."""
    study = load(TEACHING)
    started = Layout(tmp_path / "pinned" / "runs" / "studies" / "teaching")
    for run in study.runs[:2]:
        _started(started, run)
    moved = Layout(tmp_path / "elsewhere" / "teaching")
    shutil.copytree(started.out, moved.out)
    for run in study.runs[:2]:
        check_same_config(run, moved.run_dir(run))


def test_a_changed_setting_of_a_moved_run_is_still_refused(tmp_path):
    study = load(TEACHING)
    run = study.runs[0]
    started = Layout(tmp_path / "a")
    _started(started, run, learning_rate=0.1)
    moved = Layout(tmp_path / "b")
    shutil.copytree(started.out, moved.out)
    with pytest.raises(StudyError, match="learning_rate"):
        check_same_config(run, moved.run_dir(run))


def _episode(seed: int, actions: list[int]) -> EpisodeResult:
    return EpisodeResult(
        policy="rl+llm", member="highway-rl-llm-s0", seed=seed, decisions=len(actions),
        driving_s=float(len(actions)), env_return=1.0, crashed=False, mean_speed=25.0,
        lane_changes=0, speed_flips=0, agreed=1, actions=actions,
    )  # fmt: skip


def test_an_evaluation_stopped_while_writing_its_episodes_is_not_done(tmp_path):
    """A study counts an evaluation done once its ``results.csv`` and ``episodes.csv`` exist
    (``eval_done``) and never redoes it: an ``episodes.csv`` cut short by a stop while it is
    written (here: the second row's error) must not be left there."""
    folder = tmp_path / "eval" / "val-dilu" / "highway-rl-llm-s0"
    write_csv(summarize([_episode(1_300_000, [1])]), folder / "results.csv")
    broken = [_episode(1_300_000, [1, 3]), _episode(1_300_001, [9])]  # no action 9
    with pytest.raises(IndexError):
        write_episodes_csv(broken, folder / "episodes.csv")
    assert not (folder / "episodes.csv").exists()
    assert not eval_done(folder)
    write_episodes_csv(broken[:1], folder / "episodes.csv")
    assert eval_done(folder)
    assert len((folder / "episodes.csv").read_text().splitlines()) == 2


def _row(arm: str, seed: int | str, episode: int, decisions: int, speed: float) -> dict:
    return {
        "env": "highway", "setting": "dilu", "shield": False, "arm": arm, "seed": seed,
        "episode_seed": 1_100_000 + episode, "decisions": decisions, "mean_speed": speed,
        "success": decisions == 30, "crashed": decisions < 30,
    }  # fmt: skip


def test_the_speed_target_is_over_decisions_as_issue_26_declares_it():
    """ "Mean per-seed speed (trainer.evaluate's, over decisions) at least the teacher's": a run
    that drives one long episode below the bar and crashes fast in a short one is below it over
    its decisions (24.86 m/s against 25), though the mean of its two episodes' speeds (27) is
    above."""
    study = dataclasses.replace(load(TEACHING), chosen="rl+dqfd")
    rows = [
        _row("llm", "", 0, 30, 25.0), _row("llm", "", 1, 30, 25.0),
        _row("rl+dqfd", 0, 0, 30, 24.0), _row("rl+dqfd", 0, 1, 5, 30.0),
    ]  # fmt: skip
    speed = next(line for line in target_lines(study, rows) if line.startswith("| mean speed"))
    cells = [cell.strip() for cell in speed.strip("|").split("|")]
    assert cells[1:3] == ["25.00", "24.86"] and cells[4] == "not met"
    assert cells[3].startswith("24.86 [")  # the mean over seeds with its interval


def test_a_ratio_of_sums_per_seed_and_its_interval():
    ratios, mean = ratio_of_sums([[720.0, 150.0], [600.0]], [[30.0, 5.0], [30.0]], reps=2000)
    assert ratios == pytest.approx([870 / 35, 20.0])
    assert mean.point == pytest.approx((870 / 35 + 20.0) / 2)
    assert mean.low <= mean.point <= mean.high and mean.low >= 20.0 and mean.high <= 30.0
    ratios, mean = ratio_of_sums([[math.nan]], [[0.0]])  # an episode without decisions
    assert math.isnan(ratios[0]) and math.isnan(mean.point)


def test_the_share_of_steps_asked_counts_the_demonstrations_steps(tmp_path):
    """rl+dqfd's teacher calls are its training's answers plus its demonstration steps: its
    share of the steps the oracle was asked at counts both (the teaching study's first runs.csv
    showed 103%)."""
    study = resolve({"arms": ["rl+dqfd"], "env": {"highway": {"seeds": [0], "timesteps": 100}}})
    layout = Layout(tmp_path)
    (run,) = study.runs
    folder = layout.run_dir(run)
    folder.mkdir(parents=True)
    (folder / "model.zip").write_bytes(b"")
    progress = {"done": True, "timesteps": 100, "total": 100, "oracle_asked": 100,
                "oracle_sources": {"heuristic": 96, "cache": 4}}  # fmt: skip
    (folder / "progress.json").write_text(json.dumps(progress))
    np.savez(folder / "demonstrations.npz", actions=np.zeros(20, dtype=np.int64))
    price = LinkPrice(model="m", input=3.0, output=15.0, cache_write=3.75, cache_read=0.3)
    tokens = PromptTokens("highway", 300, 500.0, 10, "full", "test")
    prices = collect.Pricing(TeacherModel(), price, {("highway", "full"): tokens})
    (row,) = collect.arm_costs(study, collect.runs(study, layout, prices), prices)
    assert row["teacher_calls_per_run"] == 116 and row["steps_asked"] == 120
    assert row["teacher_share"] == pytest.approx(116 / 120)
