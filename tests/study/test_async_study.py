"""Issue 15's study rows on a tiny grid: ``python -m trainer.study`` with the fake teacher
(``python -m fakes.teacher`` servers) trains rl+llm (the teacher at every step) and rl+async (its
driver, ``python -m trainer.study.async_run``: its own oracle in async mode, the bootstrap through
``POST /label``, the distiller's first round and ``--watch``, the paced budget, the trainer),
evaluates both and the teacher driving itself, and reports the difference and the
non-inferiority line.

The rl+async driver and the study are SIGKILLed in the middle of its training and the study is
run again to the end: nothing of the driver outlives it, and the resume redoes neither the
bootstrap nor the first model (one study serves both, for the suite's time: a driver's start is
an oracle, a dataset, a distiller and a trainer process)."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlparse

import pytest

from trainer.study.asynchronous import TEACHER_CALLS

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "studies" / "smoke.toml"
BOOTSTRAP, CALLS = 30, 60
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
    f"async.bootstrap={BOOTSTRAP}",
    f"async.calls={CALLS}",
    "async.tranche_every=100",
    "async.distill_every=10",
    "report.noninferiority={'rl+async' = ['rl+llm', 0.05]}",
    "cost.samples=5",  # the prompt sizes the cost table prices on: any number will do here
]

pytestmark = [
    pytest.mark.slow,  # a whole study in its own process, killed and run again
    pytest.mark.skipif(
        not (ROOT / "fakes" / "teacher" / "__main__.py").is_file(),
        reason="needs the fake teacher's server, python -m fakes.teacher",
    ),
]


def _listening(url: str) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", urlparse(url).port or 0)) == 0


def _processes_of(folder: Path) -> list[int]:
    """Live processes whose command line or environment names ``folder``: the trainers, the
    distiller, and the oracles (their cache directories are in their environment)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                named = (entry / "cmdline").read_bytes() + (entry / "environ").read_bytes()
                state = (entry / "stat").read_text().split(")")[-1].split()[0]
            except OSError:
                continue
            if str(folder).encode() in named and state != "Z":
                found.append(int(entry.name))
    return found


def _study(out: Path) -> list[str]:
    cmd = [sys.executable, "-m", "trainer.study", str(SMOKE), "--out", str(out),
           "--parallel", "2", "--refresh", "5"]  # fmt: skip
    for override in TINY:
        cmd += ["--set", override]
    return cmd


def _fake_calls(log: Path) -> int:
    """The calls the fake teacher's servers of ``log`` got, over every start (each prints its
    count on the way out, SIGTERMed with the study's end or death)."""
    return sum(int(n) for n in re.findall(r"^answered \d+ of (\d+) calls", log.read_text(), re.M))


def _fakes_ended(out: Path) -> bool:
    """Whether every fake teacher's server the study started has ended (printed its count)."""
    logs = [log.read_text() for log in (out / "oracles").glob("fake-teacher-*.log")]
    return bool(logs) and all(
        len(re.findall(r"^listening on ", text, re.M)) == len(re.findall(r"^answered ", text, re.M))
        for text in logs
    )


@pytest.mark.timeout(1200)
def test_the_async_rows_with_the_fake_teacher_are_trained_evaluated_and_reported(tmp_path):
    out = tmp_path / "study"
    run = out / "runs" / "highway-rl-async-s0"
    work = out / "oracles" / "highway-rl-async-s0"
    marker, checkpoint = work / "bootstrap" / "bootstrap.json", run / "checkpoints"
    with (tmp_path / "first.log").open("wb") as first:
        proc = subprocess.Popen(_study(out), cwd=ROOT, stdout=first, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 800
    while not (marker.exists() and (checkpoint / "dqn_100_steps.zip").exists()):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError((tmp_path / "first.log").read_text()[-3000:])
        time.sleep(0.2)
    # The run's driver SIGKILLed (its children must end with it), and the study with it.
    drivers = subprocess.run(["pgrep", "-f", f"trainer.study.async_run --config {run}"],
                             capture_output=True, text=True).stdout.split()  # fmt: skip
    assert len(drivers) == 1, f"the rl+async driver was not found: {drivers}"
    os.kill(int(drivers[0]), signal.SIGKILL)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    teacher_url = json.loads((run / "async.json").read_text())["teacher_env"]["ANTHROPIC_BASE_URL"]
    deadline = time.monotonic() + 60
    while (_processes_of(tmp_path) or not _fakes_ended(out)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _processes_of(tmp_path), "a child of the killed driver or study lives on"
    assert _fakes_ended(out) and not _listening(teacher_url), "a fake teacher outlived the study"
    assert not json.loads((run / "progress.json").read_text()).get("done")
    bootstrap = json.loads(marker.read_text())
    assert bootstrap["asked"] == BOOTSTRAP and 0 < bootstrap["calls"] <= BOOTSTRAP
    made = {p: p.stat().st_mtime_ns for p in (marker, work / "first_model.json")}

    done = subprocess.run(_study(out), cwd=ROOT, capture_output=True, text=True, timeout=850)
    assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]

    # Nothing finished was redone: the bootstrap and the first model were kept, the trainer
    # continued from its checkpoint.
    text = (run / "train.log").read_text()
    assert "bootstrap: done before" in text
    assert {p: p.stat().st_mtime_ns for p in made} == made
    assert "resuming" in text.split("bootstrap: done before")[1]
    progress = json.loads((run / "progress.json").read_text())
    assert progress["done"] and progress["timesteps"] == 200
    # The trainer never waited for the teacher: its answers came from the cache or a stand-in.
    assert "claude" not in progress["oracle_sources"]
    assert progress["oracle_deferred"] > 0

    ledger = json.loads((run / TEACHER_CALLS).read_text())
    assert ledger["teacher"] == "fake:assertive" and ledger["link"] == "claude"
    assert ledger["bootstrap_calls"] == bootstrap["calls"]
    assert ledger["calls"] == ledger["bootstrap_calls"] + ledger["training_calls"]
    assert ledger["training_calls"] > 0  # the background asks under the paced budget
    assert ledger["calls"] <= CALLS
    # The ledger counts every request it sent, and the fake every one it got: equal, but for
    # requests cut off by the kill (the ledger counts a reservation of a dead process as a call).
    fake_calls = _fake_calls(out / "oracles" / "fake-teacher-0.05s.log")
    assert fake_calls <= ledger["calls"] <= fake_calls + 8  # ORACLE_LLM_CONCURRENCY in flight
    distiller = ledger["distiller"]
    assert distiller["rounds"] >= 1 and sum(distiller["decisions"].values()) == distiller["rounds"]
    decisions = (work / "distiller" / "decisions.jsonl").read_text().splitlines()
    assert len(decisions) == distiller["rounds"]
    assert _fakes_ended(out) and not _listening(teacher_url), "a fake teacher outlived the study"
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
