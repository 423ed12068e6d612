"""``make demo`` end to end, shortened: a real oracle process drives real highway-env steps."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT

pytest.importorskip("highway_env")


@pytest.mark.integration
def test_demo_drives_and_replays_from_cache(tmp_path):
    out = tmp_path / "demo"
    run = subprocess.run(
        [sys.executable, "-m", "trainer.demo", "--steps", "6", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert "oracle /metrics summary" in run.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["decisions"] >= 1
    decisions = summary["decisions"]
    assert summary["replay_answered_from_cache"] == f"{decisions}/{decisions}"
    assert summary["metrics"]["answers_by_source"]["heuristic"] == decisions
    assert summary["metrics"]["answers_by_source"]["cache"] == decisions
    steps = (out / "steps.csv").read_text().splitlines()
    assert steps[0].startswith("t,lane,speed,gap_ahead")
    assert len(steps) == decisions + 1
