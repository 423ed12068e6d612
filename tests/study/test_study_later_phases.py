"""The later phases of a study run on a study directory that was trained elsewhere: from
another checkout, moved, or given as another ``--out`` (issue 26's teaching study trains from a
pinned worktree; its validate, choose, confirm, evaluate and report phases run from a newer
one)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from trainer.study.runner import Layout, check_same_config
from trainer.study.spec import StudyError, load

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
