"""Issue 15's study rows on a tiny grid: ``python -m trainer.study`` with the fake teacher
(``python -m fakes.teacher`` servers) trains rl+llm (the teacher at every step) and rl+async (its
own oracle in async mode, bootstrap, distiller, paced budget), evaluates both and the teacher
driving itself, and reports the difference and the non-inferiority line."""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
from pathlib import Path
from urllib.parse import urlparse

import pytest

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "studies" / "smoke.toml"
TINY = [
    "teacher='fake:assertive'",
    "arms=['rl+llm', 'rl+async']",
    "train.checkpoint_every=100",
    "train.net_arch=[8]",
    "train.overlap=false",  # no env subprocess beside each trainer
    "env.highway.seeds=[0]",
    "env.highway.timesteps=200",
    "env.highway.config={vehicles_count = 5, duration = 20}",  # cheap steps: 5 others, 20 s
    "env.highway.evaluate={train = 2, dilu = 0}",
    "async.latency_s=0.05",
    "async.bootstrap=30",
    "async.calls=60",
    "async.tranche_every=100",
    "async.distill_every=10",
    "report.noninferiority={'rl+async' = ['rl+llm', 0.05]}",
]

pytestmark = [
    pytest.mark.slow,  # a whole study in its own process
    pytest.mark.skipif(
        not (ROOT / "fakes" / "teacher" / "__main__.py").is_file(),
        reason="needs the fake teacher's server, python -m fakes.teacher",
    ),
]


def _listening(url: str) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", urlparse(url).port or 0)) == 0


@pytest.mark.timeout(900)
def test_the_async_rows_with_the_fake_teacher_are_trained_evaluated_and_reported(tmp_path):
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "trainer.study", str(SMOKE), "--out", str(out),
           "--parallel", "2", "--refresh", "5"]  # fmt: skip
    for override in TINY:
        cmd += ["--set", override]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=850)
    assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]

    run = out / "runs" / "highway-rl-async-s0"
    ledger = json.loads((run / "teacher_calls.json").read_text())
    assert ledger["teacher"] == "fake:assertive" and ledger["link"] == "claude"
    assert 0 < ledger["bootstrap_calls"] <= 30 and ledger["training_calls"] > 0
    assert ledger["calls"] <= 60
    teacher_url = json.loads((run / "async.json").read_text())["teacher_env"]["ANTHROPIC_BASE_URL"]
    assert not _listening(teacher_url), "the fake teacher outlived the study"
    logs = sorted(p.name for p in (out / "oracles").glob("fake-teacher-*.log"))
    assert logs == ["fake-teacher-0.05s.log", "fake-teacher-0s.log"]

    with (out / "runs.csv").open() as f:
        rows = {r["arm"]: r for r in csv.DictReader(f)}
    assert int(rows["rl+async"]["teacher_calls"]) == ledger["calls"]
    assert int(rows["rl+async"]["deferred_answers"]) > 0
    assert int(rows["rl+llm"]["teacher_calls"]) > 0  # the claude link answered its steps
    with (out / "costs.csv").open() as f:
        costs = {r["arm"]: r for r in csv.DictReader(f)}
    assert float(costs["rl+async"]["teacher_calls_per_run"]) == ledger["calls"]
    assert float(costs["rl+async"]["cost_per_run_usd"]) < float(costs["rl+llm"]["cost_per_run_usd"])

    with (out / "episodes.csv").open() as f:
        arms = {r["arm"] for r in csv.DictReader(f)}
    assert arms == {"rl+llm", "rl+async", "llm"}
    report = (out / "report.md").read_text()
    assert "fake Anthropic Messages API on loopback, the offline stand-in for a real LLM" in report
    assert "| rl+async | 0 |" in report and "| rl+async − rl+llm |" in report
    assert "P(rl+async better than rl+llm)" in report
    assert (
        "- Non-inferiority of success rate [0-1], margin 5 points: rl+async − rl+llm = " in report
    )
    assert "its own oracle's ledger (`teacher_calls.json`" in report
