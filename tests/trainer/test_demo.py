"""``make demo`` end to end, shortened: a real oracle process drives real highway-env steps."""

from __future__ import annotations

import json

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.slow  # make demo's processes

pytest.importorskip("highway_env")


@pytest.mark.integration
@pytest.mark.timeout(1200)  # make demo's stages, one after the other: minutes on a loaded box
def test_demo_drives_and_replays_from_cache(tmp_path, capsys, monkeypatch):
    """``python -m trainer.demo``'s ``main`` in this process (the stages it runs are their own
    processes, as in ``make demo``: the oracle, the surrogate's commands, the trainers and the
    evaluation); 100 observations labeled for the surrogate."""
    from trainer import demo

    monkeypatch.chdir(ROOT)  # where make demo runs it, and its commands after it
    out = tmp_path / "demo"
    code = demo.main(
        ["--steps", "6", "--out", str(out), "--train-steps", "150", "--eval-episodes", "1",
         "--surrogate-samples", "100"]
    )  # fmt: skip
    run = capsys.readouterr()
    assert code == 0, run.out[-2000:] + run.err[-2000:]
    assert "oracle /metrics summary" in run.out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["decisions"] >= 1
    decisions = summary["decisions"]
    assert summary["replay_answered_from_cache"] == f"{decisions}/{decisions}"
    # The driven episode, then the shaped training and the evaluation, all asked the oracle.
    assert summary["metrics"]["answers_by_source"]["heuristic"] > decisions
    assert summary["metrics"]["answers_by_source"]["cache"] >= decisions
    results = (out / "eval" / "results.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in results[1:]] == ["rl", "llm", "rl+llm"]
    assert (out / "runs" / "shaped-s0" / "model.zip").exists()
    assert (out / "eval" / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert list((out / "eval" / "videos").glob("*.mp4"))
    assert "demo-output" not in run.out and str(out) in run.out  # paths printed at the end
    # The surrogate stage: a dataset labeled through /label, a report, a model swapped in that
    # then answered part of the trainer's requests.
    assert len(__import__("pandas").read_parquet(out / "surrogate" / "labels.parquet")) == 100
    assert "| raw | thesis | xgb | episodes |" in (out / "surrogate/report/report.md").read_text()
    assert "swapped in: chain cache,surrogate,heuristic" in run.out
    assert summary["answered_during_training"].get("surrogate", 0) > 0
    steps = (out / "steps.csv").read_text().splitlines()
    assert steps[0].startswith("t,lane,speed,gap_ahead")
    assert len(steps) == decisions + 1
