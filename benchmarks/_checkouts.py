"""Checkouts compared by CPU time, in process: a worker process per checkout, rounds in turn.

What :mod:`benchmarks.recommend_cpu` and :mod:`benchmarks.surrogate_throughput_cpu` share. Each
checkout (a ``git worktree`` of another commit, or this one) gets a worker process of its own:
the benchmark's own file run as a script with the checkout first on ``PYTHONPATH`` (and as its
working directory), so that the ``oracle_service`` it imports and times is that checkout's. The
workers are started first and all kept running; then each round asks every worker for one
measurement, in an order that alternates from round to round (first to last, then last to
first), so that a drift of the machine's speed falls on every checkout alike.

The protocol, one line each way: the worker prints ``ready <the oracle_service directory it
imported>`` once it is set up; ``measure N`` on its stdin asks for ``N`` passes, which it
answers with one JSON line (a number or an object: what the benchmark measures, in CPU
microseconds); any other line, or the end of its stdin, ends it.

* The parent's side: :func:`started` (the workers of some checkouts, ended on leaving),
  :class:`Worker` (one of them; :meth:`Worker.measure`) and :func:`in_turn` (the rounds).
* The worker's side: :func:`create_app` (the checkout's app factory, wherever its commit keeps
  it), :func:`cpu_us` (the CPU time of some passes, per unit) and :func:`serve` (the loop
  that answers ``measure N``).

The worker's side runs in the worker, where the checkout's packages come first and its
``benchmarks`` may predate this module: a benchmark's file run as a script imports it as the
top-level module ``_checkouts`` (the script's directory, this one, is first on ``sys.path``),
and as :mod:`benchmarks._checkouts` otherwise. Only the standard library is imported here.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["Worker", "cpu_us", "create_app", "in_turn", "serve", "start", "started"]


# --------------------------------------------------------------------------- the parent's side


@dataclass
class Worker:
    """A checkout's worker process, set up and waiting for ``measure N``."""

    tree: Path
    process: subprocess.Popen[str]
    package: str  # the oracle_service directory it imported

    def measure(self, passes: int) -> Any:
        """What the worker measured over ``passes`` passes (its JSON line, parsed)."""
        if self.process.stdin is None or self.process.stdout is None:
            raise RuntimeError("the worker was started without pipes")
        self.process.stdin.write(f"measure {passes}\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"the worker of {self.tree} ended (exit {self.process.wait()})")
        return json.loads(line)


def start(script: Path, tree: Path, args: Sequence[str]) -> Worker:
    """``python script *args`` with ``tree`` first on ``PYTHONPATH``, as its working directory,
    once it says it is ready; RuntimeError naming the tree if it ends first."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    process = subprocess.Popen(
        [sys.executable, str(script), *args],
        cwd=tree, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    if process.stdout is None or process.stdin is None:
        raise RuntimeError("the worker was started without pipes")
    ready = process.stdout.readline().split(" ", 1)
    if ready[0] != "ready":
        process.kill()
        raise RuntimeError(f"the worker of {tree} did not start (exit {process.wait()})")
    return Worker(tree, process, ready[1].strip())


@contextlib.contextmanager
def started(
    script: Path, trees: Sequence[Path], args: Sequence[str], *, wait_s: float
) -> Iterator[list[Worker]]:
    """A worker of ``script`` for each of ``trees``, started in order (each one's
    ``oracle_service`` said on stderr); on leaving, their stdin closed and each waited for up to
    ``wait_s`` seconds."""
    workers: list[Worker] = []
    try:
        for tree in trees:
            worker = start(script, tree, args)
            workers.append(worker)
            print(f"  {tree}: oracle_service from {worker.package}", file=sys.stderr)
        yield workers
    finally:
        for worker in workers:
            if worker.process.stdin is not None:
                worker.process.stdin.close()
            worker.process.wait(timeout=wait_s)


def in_turn(measures: Sequence[Callable[[], T]], rounds: int) -> list[list[T]]:
    """``rounds`` results of each of ``measures``, one of each a round, in an order that
    alternates: first to last in even rounds, last to first in odd ones."""
    results: list[list[T]] = [[] for _ in measures]
    for round_ in range(rounds):
        order = range(len(measures)) if round_ % 2 == 0 else reversed(range(len(measures)))
        for i in order:
            results[i].append(measures[i]())
    return results


# --------------------------------------------------------------------------- the worker's side


def create_app() -> Callable[..., Any]:
    """The ``create_app`` of the ``oracle_service`` on ``sys.path``: in ``oracle_service.http.app``
    since the HTTP layer has a folder of its own (9b5df36), in ``oracle_service.app`` in the
    commits before it (f024cc8 and abe5277, the figures' baselines, among them).

    Told apart by the checkout's files, not by trying the import: an editable install of this
    project finds a module the checkout lacks in this checkout instead, which would time a mix
    of the two."""
    import importlib

    import oracle_service

    package = Path(oracle_service.__file__).parent
    module = "oracle_service.http.app" if (package / "http" / "app.py").is_file() else None
    factory: Callable[..., Any] = importlib.import_module(module or "oracle_service.app").create_app
    return factory


async def cpu_us(one_pass: Callable[[], Awaitable[object]], passes: int, units: int) -> float:
    """The CPU time (``time.process_time``: this process's, its threads' included) that
    ``passes`` passes of ``one_pass`` take, in microseconds per unit (``units`` a pass)."""
    if passes < 1 or units < 1:
        raise ValueError(f"passes and units must be at least 1, got {passes} and {units}")
    t0 = time.process_time()
    for _ in range(passes):
        await one_pass()
    return (time.process_time() - t0) / (passes * units) * 1e6


async def serve(measure: Callable[[int], Awaitable[object]]) -> None:
    """Say ``ready`` and where ``oracle_service`` was imported from, then answer each
    ``measure N`` line of stdin with ``measure(N)`` as a JSON line, until another line or the
    end of stdin."""
    import oracle_service

    print(f"ready {Path(oracle_service.__file__).parent}", flush=True)
    for line in sys.stdin:
        command, _, count = line.partition(" ")
        if command != "measure":
            break
        print(json.dumps(await measure(int(count))), flush=True)
