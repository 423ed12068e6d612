"""One sweep trial inside a Ray worker: ``python -m trainer.train`` (or a study's job, which
runs it) as a child process, its ``progress.json`` reported to Tune as the trial's metrics while
it runs.

The child keeps everything a ``trainer.train`` run has (run directory, checkpoints, Monitor,
TensorBoard, its own resume), so a trial that Tune retries after its trainer died, or that an
interrupted sweep resumes, continues from the run's newest checkpoint (``--resume``). A run that
is already finished (``progress.json`` done, ``model.zip`` saved) is reported, not redone. The
child holds a lock on its run directory, so that a trainer left over from a killed sweep and
the rerun's never train one run at once.

Ray is imported here only inside the trainable: ``trainer`` itself runs without it.
"""

from __future__ import annotations

import fcntl
import ipaddress
import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

from common.files import write_atomically
from trainer.checkpoints import latest_checkpoint
from trainer.launch import die_with_parent, is_done, read_progress, stop_processes
from trainer.sweep.names import trial_name

if TYPE_CHECKING:  # the grid imports trainer.train (highway-env): not in a Ray worker
    from trainer.sweep.grid import Trial

LOCK = ".sweep.lock"  # in the run directory, held by the trainer process
PID = "trainer.pid"  # the trainer process of the trial's current attempt
LOCK_WAIT_S = 180.0  # [s] for a left-over trainer of the same run to end (it saves first)


class TrialFailed(RuntimeError):
    """The trial's trainer process ended with an error (Tune retries it: --max-failures)."""


@dataclass(frozen=True)
class Command:
    """A trial's process: ``python ARGV`` (the worker's Python) in its run directory."""

    run_dir: str
    argv: list[str]  # after the interpreter: ["-m", "trainer.train", ...]
    train: bool = True  # a trainer.train run: --resume from a checkpoint; skipped once done
    cwd: str | None = None  # where it runs (relative paths in argv); None: the run directory

    @classmethod
    def of(cls, trial: Trial, run_dir: Path, oracle_url: str) -> Command:
        return cls(str(run_dir), trial.command(run_dir, oracle_url)[1:])


@dataclass(frozen=True)
class Setup:
    """What every trial of one start shares (passed with ``tune.with_parameters``)."""

    commands: dict[str, Command]  # by trial name
    oracle_host: str | None  # the host whose loopback the oracle listens on; None: any host
    report_every: float  # [s] between looks at progress.json
    key: str | None = None  # the config key that names a trial; None: its grid values

    def name(self, config: dict[str, Any]) -> str:
        return str(config[self.key]) if self.key else trial_name(config)


def metrics(progress: dict[str, Any]) -> dict[str, Any]:
    """The numbers of a ``progress.json`` as Tune metrics (``done`` is Tune's own key:
    ``trainer_done``; the per-source counts are left out)."""
    found: dict[str, Any] = {}
    for key, value in progress.items():
        if isinstance(value, bool):
            found["trainer_done" if key == "done" else key] = int(value)
        elif isinstance(value, int | float):
            found[key] = value
    return found


def is_loopback(url: str) -> bool:
    """Whether ``url`` (or one of a comma list of oracle URLs) is on the loopback."""
    for one in url.split(","):
        host = urlsplit(one.strip()).hostname or ""
        if host == "localhost":
            return True
        try:
            if ipaddress.ip_address(host).is_loopback:
                return True
        except ValueError:
            continue
    return False


def _lock(run_dir: Path, name: str) -> int:
    """An open file descriptor holding the run directory's lock (waits for a left-over
    trainer of the same run to end)."""
    fd = os.open(run_dir / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    deadline = time.monotonic() + LOCK_WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return fd
        except BlockingIOError:
            if time.monotonic() > deadline:
                os.close(fd)
                raise TrialFailed(
                    f"{name}: another process still trains {run_dir} after "
                    f"{LOCK_WAIT_S:.0f} s (holds {run_dir / LOCK})"
                ) from None
            time.sleep(1.0)


def _child_env() -> dict[str, str]:
    """The trainer's environment: this worker's, with the code this worker runs first on
    the path (a checkout that is not installed runs its own ``trainer``)."""
    import trainer

    root = str(Path(trainer.__file__).resolve().parent.parent)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    return env


def run_trial(config: dict[str, Any], setup: Setup) -> None:
    """The Tune trainable: run the trial that ``config`` names, report its progress."""
    from ray import tune

    name = setup.name(config)
    command = setup.commands[name]
    if setup.oracle_host is not None and socket.gethostname() != setup.oracle_host:
        raise TrialFailed(
            f"{name}: the oracle listens on the loopback of host {setup.oracle_host} only, and "
            f"this trial runs on {socket.gethostname()}; give the sweep --oracle-url of an "
            "oracle every node can reach"
        )
    run_dir = Path(command.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    fd = _lock(run_dir, name)
    try:
        if command.train and is_done(run_dir):  # done before Tune could record it
            tune.report({**metrics(read_progress(run_dir)), "attempt_resumed": 1, "trial_ok": 1})
            return
        resumed = command.train and latest_checkpoint(run_dir) is not None
        before = _mtime(run_dir / "progress.json")  # an earlier attempt's: not reported again
        cmd = [sys.executable, *command.argv]
        if resumed and "--resume" not in cmd:
            cmd.append("--resume")
        with (run_dir / "train.log").open("ab") as log:
            log.write(f"\n# sweep: {' '.join(cmd)}\n".encode())
            log.flush()
            proc = subprocess.Popen(
                cmd,
                cwd=command.cwd or run_dir,
                env=_child_env(),
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # our signals only, not the terminal's
                preexec_fn=die_with_parent,  # ends with this worker, even killed
                pass_fds=(fd,),  # the child holds the run's lock too, until it ends
            )
        _write_pid(run_dir, proc.pid)
        try:
            code = _watch(proc, run_dir, setup.report_every, int(resumed), before)
        finally:
            if proc.poll() is None:
                stop_processes([proc])  # SIGINT: the trainer saves its model
    finally:
        os.close(fd)
    if code != 0:
        tail = (run_dir / "train.log").read_text(errors="replace")[-1500:]
        raise TrialFailed(f"{name}: {command.argv[1]} exited with {code}; end of its log:\n{tail}")
    tune.report({**metrics(read_progress(run_dir)), "attempt_resumed": int(resumed), "trial_ok": 1})


def _mtime(path: Path) -> int | None:
    try:
        return path.stat().st_mtime_ns
    except OSError:
        return None


def _watch(
    proc: subprocess.Popen[bytes], run_dir: Path, every: float, resumed: int, stale: int | None
) -> int:
    """Report ``progress.json`` to Tune each time this attempt's trainer rewrites it with
    other steps, until the trainer ends (the last report is the caller's)."""
    from ray import tune

    last: Any = None
    while (code := proc.poll()) is None:
        if _mtime(run_dir / "progress.json") != stale:
            progress = read_progress(run_dir)
            if progress and progress.get("timesteps") != last and not progress.get("done"):
                last = progress.get("timesteps")
                tune.report({**metrics(progress), "attempt_resumed": resumed})
        time.sleep(every)
    return code


def _write_pid(run_dir: Path, pid: int) -> None:
    write_atomically(run_dir / PID, json.dumps({"pid": pid, "host": socket.gethostname()}))
