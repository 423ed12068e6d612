"""One rl+async run end to end: ``python -m trainer.study.async_run`` (its own oracle in async
mode, the bootstrap through ``POST /label``, the distiller's first round and ``--watch``, the
paced budget, the trainer) against the wire-level fake Claude on loopback, SIGKILLed in the
middle of training and run again to the end."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fakes import FakeAnthropic
from trainer.config import TrainConfig
from trainer.envs import EnvConfig
from trainer.study.asynchronous import TEACHER_CALLS, AsyncRun, AsyncSpec

pytestmark = pytest.mark.slow  # a study run in its own process, killed and resumed

ROOT = Path(__file__).resolve().parents[2]


def by_speed(system: str, user: str) -> str:
    """A teacher that reads the ego's speed from the prompt: learnable, and not the heuristic."""
    match = re.search(r"driving at ([\d.]+) m/s", user)
    if match is None:
        raise ValueError("no ego speed in the prompt")
    action = "FASTER" if float(match.group(1)) < 24.0 else "SLOWER"
    return f"Speed decides.\nFinal decision: {action}"


def _children_of(folder: Path) -> list[int]:
    """Processes whose command line names ``folder`` (the trainer, the oracle, the distiller)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
                state = (entry / "stat").read_text().split(")")[-1].split()[0]
            except OSError:
                continue
            if str(folder) in cmdline and state != "Z":
                found.append(int(entry.name))
    return found


def _wait(condition, proc: subprocess.Popen[bytes], log: Path, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"the driver ended or timed out:\n{log.read_text()[-3000:]}")
        time.sleep(0.2)


@pytest.mark.timeout(600)
def test_an_async_run_killed_mid_training_resumes_without_redoing_its_bootstrap(tmp_path):
    run_dir, work = tmp_path / "run", tmp_path / "oracle"
    spec = AsyncSpec(latency_s=0.05, bootstrap=30, calls=60, tranche_every=100, distill_every=10)
    config = TrainConfig(
        shaping="oracle", timesteps=200, seed=0, out=run_dir, progress_bar=False,
        net_arch=(8,), learning_starts=50, buffer_size=1000, checkpoint_every=100,
        progress_every=0.5, overlap=False,  # no env subprocess beside the trainer
        env=EnvConfig(vehicles_count=5, duration=20),  # cheap steps: five other vehicles
    )  # fmt: skip
    planned, job_file, log = tmp_path / "planned.json", tmp_path / "async.json", tmp_path / "log"
    planned.write_text(json.dumps(config.to_dict(), default=str))
    cmd = [sys.executable, "-m", "trainer.study.async_run", "--config", str(planned),
           "--async", str(job_file)]  # fmt: skip
    with FakeAnthropic(answer=by_speed, latency=spec.latency_s) as fake:
        env = {"ANTHROPIC_BASE_URL": fake.url, "ANTHROPIC_API_KEY": "sk-test"}
        job_file.write_text(AsyncRun(spec, work, "claude", "fake:speed", 0, env).to_json())
        with log.open("ab") as out:
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
        marker = work / "bootstrap" / "bootstrap.json"
        checkpoint = run_dir / "checkpoints" / "dqn_100_steps.zip"
        _wait(lambda: marker.exists() and checkpoint.exists(), proc, log, 400)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 60
        while _children_of(tmp_path) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _children_of(tmp_path), "a child of the killed driver lives on"
        bootstrap = json.loads(marker.read_text())
        assert bootstrap["asked"] == 30 and 0 < bootstrap["calls"] <= 30
        made = {p: p.stat().st_mtime_ns for p in (marker, work / "first_model.json")}

        with log.open("ab") as out:
            code = subprocess.call(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT,
                                   timeout=400)  # fmt: skip
        text = log.read_text()
        assert code == 0, text[-3000:]
        fake_calls = fake.calls

    # Nothing finished was redone: the bootstrap and the first model were kept, the trainer
    # continued from its checkpoint.
    assert "bootstrap: done before" in text
    assert {p: p.stat().st_mtime_ns for p in made} == made
    assert "resuming" in (text.split("bootstrap: done before")[1])
    progress = json.loads((run_dir / "progress.json").read_text())
    assert progress["done"] and progress["timesteps"] == 200
    # The trainer never waited for the teacher: its answers came from the cache or a stand-in.
    assert "claude" not in progress["oracle_sources"]
    assert progress["oracle_deferred"] > 0

    record = json.loads((run_dir / TEACHER_CALLS).read_text())
    assert record["bootstrap_calls"] == bootstrap["calls"]
    assert record["calls"] == record["bootstrap_calls"] + record["training_calls"]
    assert record["training_calls"] > 0  # the background asks under the paced budget
    assert record["calls"] <= spec.calls
    # The ledger counts every request it sent, and the fake every one it got: equal, but for
    # requests cut off by the kill (the ledger counts a reservation of a dead process as a call).
    assert fake_calls <= record["calls"] <= fake_calls + 8  # ORACLE_LLM_CONCURRENCY in flight
    distiller = record["distiller"]
    assert distiller["rounds"] >= 1 and sum(distiller["decisions"].values()) == distiller["rounds"]
    decisions = (work / "distiller" / "decisions.jsonl").read_text().splitlines()
    assert len(decisions) == distiller["rounds"]
