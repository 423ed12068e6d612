"""Every teaching method trains and evaluates with and without the shield; those whose resume
carries state of their own continue it after SIGKILL: small real runs (real highway-env, real
SB3, a real oracle process on loopback).

The runs are made once for the module, each env in its trainer's process (``--no-overlap``: the
overlap's subprocess envs are tests/trainer/test_overlap.py's) but the combination's, which is
killed and resumed with the overlap on (a study's default for shaped runs). The methods of
:data:`RESUMED` are ``python -m trainer.train`` processes killed at their first checkpoint and
resumed in a new one, and their state is checked where it shows: the placebo's generator; the
guide's schedule (``teach_steps``, which drives the jump-start's horizon and counts the shield's
steps), the demonstrations (not asked again, not pretrained on again) and the decaying schedules
of the demonstration share and the distillation weight, all in the combination. The others carry
nothing of their own across a resume but the guide's counts (advice's look-back potential
restarts with the episode the resumed envs reset) and train once, one after the other through
``trainer.train``'s command line in one process, for the suite's time (a process start imports
highway-env and SB3: seconds). The resume every run shares is tests/trainer/test_train.py's
(``test_train_shaped_and_resume``), tests/trainer/test_teaching.py's (the envs' streams) and
tests/study/test_study.py's (a study killed mid-training). Then all runs are evaluated together,
in this process, through ``trainer.evaluate``'s command line once per shield setting
(``python -m trainer.evaluate`` itself runs in every study test)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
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

COMBO = "rl+llm+dqfd+distill+shield"
METHODS = {  # the method's trainer.train options, as a study arm sets them
    "rl+placebo": ["--shaping", "placebo"],
    "rl+advice": ["--shaping", "advice"],
    "rl+jsrl": ["--jump-start", "4"],
    "rl+dqfd": ["--demonstrations", "30", "--demo-pretrain", "20"],
    "rl+distill": ["--distill-weight", "1.0"],
    "rl+shield": ["--shield"],
    COMBO: [
        "--shaping", "match", "--demonstrations", "30", "--demo-pretrain", "20",
        "--distill-weight", "1.0", "--shield",
        "--teach-fraction", "1.0",  # its schedules still decay after the resume, where it is read
    ],
}  # fmt: skip
RESUMED = ("rl+placebo", COMBO)  # killed at their first checkpoint and resumed
ONCE = tuple(name for name in METHODS if name not in RESUMED)  # trained once, in one process
TOTAL, FIRST = 60, 30  # [steps] of every run; its first checkpoint
TINY = [
    "--timesteps", str(TOTAL), "--checkpoint-every", str(FIRST), "--duration", "6",
    "--net-arch", "8", "--learning-starts", "20", "--buffer-size", "500", "--no-progress",
]  # fmt: skip
OVERLAPPED = COMBO  # the one run whose env steps in a subprocess beside the gradient step


def _train_argv(name: str, out: Path, url: str) -> list[str]:
    overlap = [] if name == OVERLAPPED else ["--no-overlap"]
    return [*TINY, *METHODS[name], *overlap, "--out", str(out), "--oracle-url", url,
            "--oracle-required"]  # fmt: skip


# trainer.train's command line for each run of argv[1] ({name: argv}), one after the other.
TRAIN_EACH = """
import json, sys
from trainer.train import main
exits = {}
for name, argv in json.loads(sys.argv[1]).items():
    print(f"### {name}", flush=True)
    exits[name] = main(argv)
print(json.dumps(exits), flush=True)
sys.exit(max(exits.values()))
"""


def _start(command: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("ab") as out:
        return subprocess.Popen(
            [sys.executable, *command], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT
        )


@dataclass
class Run:
    """One method's run (:data:`RESUMED`): a trainer killed at its first checkpoint, then
    another resuming it to its end."""

    name: str
    out: Path
    url: str
    proc: subprocess.Popen[bytes] | None = None
    killed: dict[str, Any] | None = None  # at the kill: the checkpoint's stats, the demos' mtime
    resumed_pid: int | None = None
    exit: int | None = None  # the resumed process's exit code

    def start(self, resume: bool = False) -> None:
        argv = [*_train_argv(self.name, self.out, self.url), *(["--resume"] if resume else [])]
        self.proc = _start(["-m", "trainer.train", *argv], self.log_path)

    def advance(self) -> bool:
        """Move the run on; True once it has been killed, resumed and has ended."""
        assert self.proc is not None
        if self.exit is not None:
            return True
        if self.killed is not None:  # the resumed process
            if self.proc.poll() is None:
                return False
            self.exit = self.proc.returncode
            return True
        checkpoints = self.out / "checkpoints"
        if (checkpoints / f"dqn_{FIRST}_steps.zip").exists():
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=30)
            demos = self.out / "demonstrations.npz"
            stats = checkpoints / f"oracle_stats_{FIRST}_steps.json"
            self.killed = {
                "stats": json.loads(stats.read_text()),
                "demos_mtime": demos.stat().st_mtime_ns if demos.exists() else None,
            }
            self.start(resume=True)
            assert self.proc is not None
            self.resumed_pid = self.proc.pid
        elif self.proc.poll() is not None:
            raise AssertionError(f"{self.name} ended before its first checkpoint: {self.log()}")
        return False

    @property
    def log_path(self) -> Path:
        return self.out.with_suffix(".log")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


@dataclass
class Once:
    """The runs of :data:`ONCE`, trained to their end one after the other in one process."""

    runs: dict[str, Path]
    url: str
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    exits: dict[str, int] | None = None  # method -> trainer.train's exit code

    def start(self) -> None:
        each = {name: _train_argv(name, out, self.url) for name, out in self.runs.items()}
        self.proc = _start(["-c", TRAIN_EACH, json.dumps(each)], self.log_path)

    def advance(self) -> bool:
        assert self.proc is not None
        if self.proc.poll() is None:
            return False
        lines = self.log().splitlines()
        self.exits = next(
            (json.loads(line) for line in reversed(lines) if line.startswith('{"')), {}
        )
        return True

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


def _evaluate(runs: dict[str, Path], url: str, folder: Path, shield: bool) -> list[dict[str, str]]:
    from trainer.evaluate import main

    argv = ["--runs", *map(str, runs.values()), "--policies", ",".join(runs), "--episodes", "1",
            "--videos", "0", "--oracle-url", url, "--out", str(folder),
            *(["--shield"] if shield else [])]  # fmt: skip
    assert main(argv) == 0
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
        folder = {name: root / name.replace("+", "-") for name in METHODS}
        resumed = {name: Run(name, folder[name], server.url) for name in RESUMED}
        once = Once({name: folder[name] for name in ONCE}, server.url, root / "once.log")
        waiting: list[Run | Once] = [*resumed.values(), once]
        active: list[Run | Once] = []
        deadline = time.monotonic() + 600
        while waiting or active:
            while waiting and len(active) < 2:  # two cores: two processes at a time
                job = waiting.pop(0)
                job.start()
                active.append(job)
            active = [job for job in active if not job.advance()]
            assert time.monotonic() < deadline, f"unfinished: {active}"
            time.sleep(0.2)
        evaluations = {
            shield: _evaluate(folder, server.url, root / f"eval-shield-{shield}", shield)
            for shield in (False, True)
        }
        yield {"folder": folder, "resumed": resumed, "once": once, "evaluations": evaluations}
    finally:
        server.stop()


@pytest.mark.parametrize("name", list(METHODS))
def test_a_method_trains_to_its_end(name, taught):
    out = taught["folder"][name]
    if name in RESUMED:
        run = taught["resumed"][name]
        assert run.exit == 0, run.log()[-3000:]
    else:
        once = taught["once"]
        assert once.exits is not None and once.exits.get(name) == 0, once.log()[-3000:]
    config = json.loads((out / "config.json").read_text())
    assert config["method"] == name
    assert ("placebo" in config["teacher"]) == (name == "rl+placebo")
    progress = json.loads((out / "progress.json").read_text())
    assert progress["done"] and progress["timesteps"] == TOTAL
    assert progress["oracle_asked"] == TOTAL  # every step had its teacher's answer
    if {"--shield", "--jump-start"} & set(METHODS[name]):
        assert progress["teach_steps"] == TOTAL  # the guide counted every step


def _scalars(run_dir: Path, tag: str, pid: int | None = None) -> list[tuple[int, float]]:
    """(step, value) of TensorBoard scalar ``tag`` in ``run_dir/tb`` (of process ``pid``'s
    event files only, if given: their names end in ``.<pid>.<n>``)."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    found = []
    for path in sorted((run_dir / "tb").rglob("events.out.tfevents.*")):
        if pid is not None and path.name.split(".")[-2] != str(pid):
            continue
        for event in EventFileLoader(str(path)).Load():
            for value in event.summary.value:
                if value.tag == tag:
                    number = (
                        value.tensor.float_val[0] if value.tensor.float_val else value.simple_value
                    )
                    found.append((event.step, float(number)))
    return found


def _resumed(taught: dict[str, Any], name: str) -> tuple[Run, dict[str, Any], dict[str, Any]]:
    """The run, the shaping's counts at its checkpoint, and at its end."""
    run = taught["resumed"][name]
    assert run.killed is not None and run.exit == 0, run.log()[-3000:]
    return run, run.killed["stats"], json.loads((run.out / "progress.json").read_text())


@pytest.mark.parametrize("name", RESUMED)
def test_a_killed_run_resumes_from_its_checkpoint(name, taught):
    run, at_kill, progress = _resumed(taught, name)
    assert f"resuming {run.out} at {FIRST} steps" in run.log()
    # Every step asked once across the kill: the counts continued from the checkpoint.
    assert at_kill["oracle_asked"] == FIRST and progress["oracle_asked"] == TOTAL


def test_the_placebos_generator_continues_after_sigkill(taught):
    """Call k draws from default_rng([seed, k]) (trainer.teaching.rewards.PlaceboTeacher): the
    resumed run went on from call 30, not 0 (which would repeat the first draws, counting 30)."""
    _, at_kill, progress = _resumed(taught, "rl+placebo")
    assert at_kill["placebo_calls"] == FIRST and progress["placebo_calls"] == TOTAL
    assert progress["oracle_sources"] == {"placebo": TOTAL}


def test_the_guides_schedule_continues_after_sigkill(taught):
    """The shield's steps here; the jump-start's horizon is a function of them
    (tests/trainer/test_teaching.py)."""
    _, at_kill, progress = _resumed(taught, COMBO)
    assert at_kill["teach_steps"] == FIRST and progress["teach_steps"] == TOTAL


def test_the_demonstrations_are_not_asked_for_again_after_sigkill(taught):
    run, _, _ = _resumed(taught, COMBO)
    assert (run.out / "demonstrations.npz").stat().st_mtime_ns == run.killed["demos_mtime"]
    log = run.log()
    resumed_log = log.split(f"resuming {run.out} at")[1]
    assert "demonstrations:" not in resumed_log and "pretraining on" not in resumed_log
    assert log.count("pretraining on 30 demonstrations") == 1


def test_the_decaying_schedules_continue_after_sigkill(taught):
    """Over the whole run (--teach-fraction 1.0): a gradient step after step s uses
    1 - s / 60 of the demonstration share and the distillation weight, logged at the next
    step's episode end; had the resume restarted them, the resumed process's values would be
    1 - (s - 30) / 30."""
    run, _, _ = _resumed(taught, COMBO)
    for tag, start in (("teach/distill_lambda", 1.0), ("teach/demo_share", 0.25)):
        assert _scalars(run.out, tag, run.resumed_pid), f"the resumed process logged no {tag}"
        for step, value in _scalars(run.out, tag):
            assert step > 20 and value == pytest.approx(
                start * (1 - (step - 1) / TOTAL), abs=1e-4
            ), (tag, step, value)


@pytest.mark.parametrize("shield", [False, True])
def test_every_method_evaluates_with_and_without_the_shield(shield, taught):
    rows = taught["evaluations"][shield]
    assert sorted({r["policy"] for r in rows}) == sorted(METHODS)
    assert len(rows) == len(METHODS)  # one episode each
    if not shield:
        assert all(int(r["shield_interventions"]) == 0 for r in rows)
