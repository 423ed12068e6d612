"""Every teaching method trains, resumes after SIGKILL and evaluates with and without the shield:
small real runs (real highway-env, real SB3, a real oracle process on loopback).

The runs are made once for the module (two at a time, each killed at its first checkpoint and
resumed), then evaluated together in one ``trainer.evaluate --runs`` per shield setting, to
keep the suite's time: the tests share one xdist worker."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("stable_baselines3")

from tests.conftest import ROOT, OracleProcess

pytestmark = [
    pytest.mark.slow,
    pytest.mark.integration,
    pytest.mark.xdist_group("teaching-runs"),
]  # trainer and oracle processes

METHODS = {  # the method's trainer.train options, as a study arm sets them
    "rl+placebo": ["--shaping", "placebo"],
    "rl+advice": ["--shaping", "advice"],
    "rl+jsrl": ["--jump-start", "4"],
    "rl+dqfd": ["--demonstrations", "30", "--demo-pretrain", "20"],
    "rl+distill": ["--distill-weight", "1.0"],
    "rl+shield": ["--shield"],
    "rl+llm+dqfd+distill+shield": [
        "--shaping", "match", "--demonstrations", "30", "--demo-pretrain", "20",
        "--distill-weight", "1.0", "--shield",
    ],
}  # fmt: skip
TINY = [
    "--timesteps", "90", "--checkpoint-every", "30", "--duration", "6", "--net-arch", "8",
    "--learning-starts", "20", "--buffer-size", "500", "--no-progress",
]  # fmt: skip


@dataclass
class Run:
    """One method's run: killed at its first checkpoint, then resumed to its end."""

    name: str
    out: Path
    url: str
    proc: subprocess.Popen[bytes] | None = None
    killed_config: dict[str, Any] = field(default_factory=dict)
    demos_mtime: int | None = None
    resumed: int | None = None  # the resumed process's exit code

    def start(self, resume: bool = False) -> None:
        cmd = [sys.executable, "-m", "trainer.train", *TINY, *METHODS[self.name],
               "--out", str(self.out), "--oracle-url", self.url, "--oracle-required"]  # fmt: skip
        log = self.out.with_suffix(".log").open("ab")
        self.proc = subprocess.Popen(
            [*cmd, *(["--resume"] if resume else [])],
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip

    def advance(self) -> bool:
        """Move the run on; True once it has been killed, resumed and has ended."""
        assert self.proc is not None
        if self.resumed is not None:
            return True
        if self.killed_config:  # the resumed process
            if self.proc.poll() is None:
                return False
            self.resumed = self.proc.returncode
            return True
        if (self.out / "checkpoints" / "dqn_30_steps.zip").exists():
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=30)
            self.killed_config = json.loads((self.out / "config.json").read_text())
            demos = self.out / "demonstrations.npz"
            self.demos_mtime = demos.stat().st_mtime_ns if demos.exists() else None
            self.start(resume=True)
        elif self.proc.poll() is not None:
            raise AssertionError(f"{self.name} ended before its first checkpoint: {self.log()}")
        return False

    def log(self) -> str:
        return self.out.with_suffix(".log").read_text(errors="replace")[-3000:]


def _evaluate(runs: dict[str, Run], url: str, folder: Path, shield: bool) -> list[dict[str, str]]:
    cmd = [sys.executable, "-m", "trainer.evaluate", "--runs", *(str(r.out) for r in runs.values()),
           "--policies", ",".join(runs), "--episodes", "2", "--videos", "0", "--oracle-url", url,
           "--out", str(folder), *(["--shield"] if shield else [])]  # fmt: skip
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    with (folder / "episodes.csv").open() as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def taught(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    root = tmp_path_factory.mktemp("teaching-runs")
    server = OracleProcess(
        {"ORACLE_CHAIN": "cache,heuristic", "ORACLE_CACHE_DIR": str(root / "cache")},
        root / "oracle.log",
    ).start()
    try:
        runs = {name: Run(name, root / name.replace("+", "-"), server.url) for name in METHODS}
        waiting, active = list(runs.values()), []
        deadline = time.monotonic() + 600
        while waiting or active:
            while waiting and len(active) < 2:  # two cores: two trainings at a time
                run = waiting.pop(0)
                run.start()
                active.append(run)
            active = [run for run in active if not run.advance()]
            assert time.monotonic() < deadline, f"runs unfinished: {[r.name for r in active]}"
            time.sleep(0.2)
        evaluations = {
            shield: _evaluate(runs, server.url, root / f"eval-shield-{shield}", shield)
            for shield in (False, True)
        }
        yield {"runs": runs, "evaluations": evaluations}
    finally:
        server.stop()


@pytest.mark.parametrize("name", list(METHODS))
def test_a_method_trains_and_resumes_after_sigkill(name, taught):
    run = taught["runs"][name]
    assert run.resumed == 0, run.log()
    assert run.killed_config["method"] == name
    assert ("placebo" in run.killed_config["teacher"]) == (name == "rl+placebo")
    progress = json.loads((run.out / "progress.json").read_text())
    assert progress["done"] and progress["timesteps"] == 90
    if run.demos_mtime is not None:  # the demonstrations were not asked for again
        assert (run.out / "demonstrations.npz").stat().st_mtime_ns == run.demos_mtime
    if {"--shield", "--jump-start"} & set(METHODS[name]):
        assert progress["teach_steps"] == 90  # the guide's schedule continued over the resume


@pytest.mark.parametrize("shield", [False, True])
def test_every_method_evaluates_with_and_without_the_shield(shield, taught):
    rows = taught["evaluations"][shield]
    assert sorted({r["policy"] for r in rows}) == sorted(METHODS)
    assert len(rows) == 2 * len(METHODS)
    if not shield:
        assert all(int(r["shield_interventions"]) == 0 for r in rows)
