"""``python -m trainer.launch --workers N …``: N training processes against one oracle.

    python -m trainer.launch --workers 4 --oracle-url http://127.0.0.1:8000 --out runs/sweep \\
        -- --shaping oracle --timesteps 100000

Worker *i* runs ``python -m trainer.train`` with ``--seed SEED0+i --out OUT/worker-i`` and every
argument after ``--`` (so any train option can be set for all). ``--prompts full,minimal``
gives the workers prompt variants in turn (to compare them under one budget). Their
``progress.json`` files are shown together, refreshed every second; each worker's output goes
to ``OUT/worker-i/train.log``. ``--parallel K`` runs K at a time (the others wait their
turn); :func:`run_jobs` is that scheduler, which ``trainer.study`` uses too.
Ctrl-C stops every worker cleanly (each saves its model), and a
worker that fails is reported with the end of its log.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.processes import die_with_parent
from trainer.client import url_list

POLL_S = 0.5  # [s] how often the scheduler looks for ended jobs between table refreshes


def _interruptible() -> None:
    """In the child before exec: a process started in the background inherits SIGINT ignored,
    and Python then installs no KeyboardInterrupt handler; the workers must stop on our SIGINT.
    They also end with this supervisor (:func:`die_with_parent`)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    die_with_parent()


def train_command(
    seed: int, out: Path, oracle_url: str, extra: Sequence[str] = (), prompt: str | None = None
) -> list[str]:
    """``python -m trainer.train`` of one run (no progress bar): its seed, run directory,
    oracle and prompt variant, then ``extra`` (any other train options)."""
    cmd = [
        sys.executable, "-m", "trainer.train",
        "--seed", str(seed), "--out", str(out),
        "--oracle-url", oracle_url, "--no-progress",
    ]  # fmt: skip
    if prompt:
        cmd += ["--prompt", prompt]
    return cmd + list(extra)


def worker_commands(args: argparse.Namespace, extra: list[str]) -> list[tuple[Path, list[str]]]:
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    prompts = [p for p in (args.prompts or "").split(",") if p]
    commands = []
    for i in range(args.workers):
        out = args.out / f"worker-{i}"
        prompt = prompts[i % len(prompts)] if prompts else None
        commands.append((out, train_command(args.seed0 + i, out, args.oracle_url, extra, prompt)))
    return commands


def read_progress(out: Path) -> dict[str, Any]:
    try:
        return json.loads((out / "progress.json").read_text())
    except (OSError, ValueError):
        return {}


def is_done(out: Path) -> bool:
    """A run whose training reached its total (``progress.json`` says done) and saved it."""
    progress = read_progress(out)
    return (
        bool(progress.get("done"))
        and progress.get("timesteps", 0) >= progress.get("total", 1)
        and (out / "model.zip").is_file()
    )


def render(rows: list[tuple[str, dict[str, Any], str]]) -> str:
    lines = [
        f"{'worker':<10} {'state':<8} {'steps':>15} {'steps/s':>8} {'return':>8} {'oracle':>14}"
    ]
    for name, progress, state in rows:
        steps = f"{progress.get('timesteps', 0)}/{progress.get('total', '?')}"
        rate = progress.get("steps_per_s")
        ret = progress.get("recent_return")
        oracle = ""
        if "oracle_asked" in progress:
            oracle = f"{progress['oracle_agreement']:.0%} agr {progress['oracle_missed']} miss"
        lines.append(
            f"{name:<10} {state:<8} {steps:>15} {rate if rate is not None else '-':>8} "
            f"{f'{ret:.2f}' if ret is not None else '-':>8} {oracle:>14}"
        )
    return "\n".join(lines)


@dataclass
class Job:
    """One process of a launch: ``cmd``, with ``progress.json`` and ``train.log`` in ``out``."""

    name: str
    out: Path
    cmd: list[str]


Render = Callable[[list[tuple[str, dict[str, Any], str]]], str]


def run_jobs(
    jobs: Sequence[Job],
    parallel: int,
    *,
    refresh: float = 1.0,
    render: Render = render,
    announce: str = "",
) -> list[str]:
    """Run ``jobs``, at most ``parallel`` at a time, in order; show ``render(rows)`` of every
    job (``waiting``, ``running``, ``done``, ``exit N``) every ``refresh`` seconds. Returns the
    names of the jobs that failed, each reported with the end of its log. On Ctrl-C (or SIGINT)
    the running jobs are stopped (each saves its model), the waiting ones are not started, and
    KeyboardInterrupt is raised again."""
    if parallel < 1:
        raise ValueError(f"parallel must be >= 1, got {parallel}")
    waiting = list(jobs)
    running: dict[str, subprocess.Popen[bytes]] = {}
    codes: dict[str, int] = {}
    interactive = sys.stdout.isatty()
    if announce:
        print(announce, flush=True)
    shown = -math.inf  # when the table was last printed
    try:
        while True:
            while waiting and len(running) < parallel:
                job = waiting.pop(0)
                job.out.mkdir(parents=True, exist_ok=True)
                with (job.out / "train.log").open("ab") as log:
                    # Own process group: a Ctrl-C at the terminal reaches us once; we pass it on.
                    running[job.name] = subprocess.Popen(
                        job.cmd,
                        stdout=log,
                        stderr=subprocess.STDOUT,
                        start_new_session=True,
                        preexec_fn=_interruptible,
                    )
            ended = False
            for name, proc in list(running.items()):
                if (code := proc.poll()) is not None:
                    codes[name] = code
                    del running[name]
                    ended = True
            if ended and waiting:
                continue  # start the next job now, not after the refresh interval
            now = time.monotonic()
            if now - shown < refresh and (running or waiting):
                time.sleep(min(POLL_S, refresh))
                continue
            shown = now
            rows = []
            for job in jobs:
                code = codes.get(job.name)
                state = (
                    "running" if job.name in running
                    else "waiting" if code is None
                    else "done" if code == 0
                    else f"exit {code}"
                )  # fmt: skip
                rows.append((job.name, read_progress(job.out), state))
            table = render(rows)
            if interactive:
                sys.stdout.write("\x1b[H\x1b[J" + table + "\n")
            else:
                print(table, flush=True)
            if not running and not waiting:
                break
    except KeyboardInterrupt:
        print("\nstopping the running jobs (each saves its model) ...", flush=True)
        stop_processes(list(running.values()))
        raise
    failed = [job for job in jobs if codes.get(job.name) != 0]
    for job in failed:
        tail = (job.out / "train.log").read_text(errors="replace")[-1500:]
        print(f"\n{job.name} failed with exit code {codes.get(job.name)}; end of its log:\n{tail}")
    return [job.name for job in failed]


def stop_processes(procs: list[subprocess.Popen[bytes]]) -> None:
    """SIGINT to every process; again every few seconds (a signal that lands while a worker is
    still starting up can be lost); SIGKILL after a minute."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + 60
    for proc in procs:
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGINT)
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # Ctrl-C is this supervisor's way to stop, even when started from a background shell.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    extra: list[str] = []
    if "--" in argv:
        cut = argv.index("--")
        argv, extra = argv[:cut], argv[cut + 1 :]
    parser = argparse.ArgumentParser(
        prog="python -m trainer.launch", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--parallel", type=int, default=None, help="workers at a time (default: all of them)"
    )
    parser.add_argument("--seed0", type=int, default=0)
    parser.add_argument(
        "--oracle-url",
        type=url_list,
        default=os.environ.get("ORACLE_URL", "http://127.0.0.1:8000"),
        help="the oracle's URL, or several separated by commas (each worker spreads its "
        "requests over them and fails over)",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/launch"))
    parser.add_argument("--prompts", default=None, help="comma list of prompt variants, in turn")
    parser.add_argument("--refresh", type=float, default=1.0, help="[s] between progress updates")
    args = parser.parse_args(argv)
    try:
        commands = worker_commands(args, extra)
        parallel = args.parallel if args.parallel is not None else len(commands)
        if parallel < 1:
            raise ValueError(f"--parallel must be >= 1, got {parallel}")
    except ValueError as exc:
        parser.error(str(exc))
    jobs = [Job(f"worker-{i}", out, cmd) for i, (out, cmd) in enumerate(commands)]
    try:
        failed = run_jobs(
            jobs,
            parallel,
            refresh=args.refresh,
            announce=f"starting {len(jobs)} worker(s), {parallel} at a time, against "
            f"{args.oracle_url}; logs in {args.out}/worker-*/",
        )
    except KeyboardInterrupt:
        return 130
    print(f"\n{len(jobs) - len(failed)}/{len(jobs)} worker(s) finished; runs in {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
