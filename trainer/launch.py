"""``python -m trainer.launch --workers N …``: N training processes against one oracle.

    python -m trainer.launch --workers 4 --oracle-url http://127.0.0.1:8000 --out runs/sweep \\
        -- --shaping oracle --timesteps 100000

Worker *i* runs ``python -m trainer.train`` with ``--seed SEED0+i --out OUT/worker-i`` and every
argument after ``--`` (so any train option can be set for all). ``--prompts full,minimal``
gives the workers prompt variants in turn (to compare them under one budget). Their
``progress.json`` files are shown together, refreshed every second; each worker's output goes
to ``OUT/worker-i/train.log``. Ctrl-C stops every worker cleanly (each saves its model), and a
worker that fails is reported with the end of its log.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def _interruptible() -> None:
    """In the child before exec: a process started in the background inherits SIGINT ignored,
    and Python then installs no KeyboardInterrupt handler; the workers must stop on our SIGINT."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def worker_commands(args: argparse.Namespace, extra: list[str]) -> list[tuple[Path, list[str]]]:
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    prompts = [p for p in (args.prompts or "").split(",") if p]
    commands = []
    for i in range(args.workers):
        out = args.out / f"worker-{i}"
        cmd = [
            sys.executable, "-m", "trainer.train",
            "--seed", str(args.seed0 + i), "--out", str(out),
            "--oracle-url", args.oracle_url, "--no-progress",
        ]  # fmt: skip
        if prompts:
            cmd += ["--prompt", prompts[i % len(prompts)]]
        commands.append((out, cmd + extra))
    return commands


def read_progress(out: Path) -> dict[str, Any]:
    try:
        return json.loads((out / "progress.json").read_text())
    except (OSError, ValueError):
        return {}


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
    parser.add_argument("--seed0", type=int, default=0)
    parser.add_argument(
        "--oracle-url", default=os.environ.get("ORACLE_URL", "http://127.0.0.1:8000")
    )
    parser.add_argument("--out", type=Path, default=Path("runs/launch"))
    parser.add_argument("--prompts", default=None, help="comma list of prompt variants, in turn")
    parser.add_argument("--refresh", type=float, default=1.0, help="[s] between progress updates")
    args = parser.parse_args(argv)
    try:
        commands = worker_commands(args, extra)
    except ValueError as exc:
        parser.error(str(exc))

    procs: list[tuple[str, Path, subprocess.Popen[bytes]]] = []
    for i, (out, cmd) in enumerate(commands):
        out.mkdir(parents=True, exist_ok=True)
        log = (out / "train.log").open("wb")
        # Own process group: a Ctrl-C at the terminal reaches us once, and we pass it on.
        proc = subprocess.Popen(
            cmd,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_interruptible,
        )
        procs.append((f"worker-{i}", out, proc))
    print(f"started {len(procs)} worker(s) against {args.oracle_url}; logs in {args.out}/worker-*/")
    interactive = sys.stdout.isatty()
    failed: list[str] = []
    try:
        while True:
            rows = []
            for name, out, proc in procs:
                code = proc.poll()
                state = "running" if code is None else ("done" if code == 0 else f"exit {code}")
                rows.append((name, read_progress(out), state))
            table = render(rows)
            if interactive:
                sys.stdout.write("\x1b[H\x1b[J" + table + "\n")
            else:
                print(table, flush=True)
            if all(proc.poll() is not None for _, _, proc in procs):
                break
            time.sleep(args.refresh)
    except KeyboardInterrupt:
        print("\nstopping the workers (each saves its model) ...")
        for _, _, proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        # Ask again every few seconds (a signal that lands while a worker is still starting up
        # can be lost), then give up after a minute.
        deadline = time.monotonic() + 60
        for _, _, proc in procs:
            while proc.poll() is None and time.monotonic() < deadline:
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.send_signal(signal.SIGINT)
            if proc.poll() is None:
                proc.kill()
        return 130
    for name, out, proc in procs:
        if proc.returncode != 0:
            failed.append(name)
            tail = (out / "train.log").read_text(errors="replace")[-1500:]
            print(f"\n{name} failed with exit code {proc.returncode}; end of its log:\n{tail}")
    print(f"\n{len(procs) - len(failed)}/{len(procs)} worker(s) finished; runs in {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
