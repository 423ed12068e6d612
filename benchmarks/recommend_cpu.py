"""CPU time per cached ``/recommend`` request, in process, through the service's real ASGI app.

No server and no sockets: each checkout's app (``create_app``, chain ``cache,heuristic``, its
lifespan run) is called with raw ASGI messages in a worker process of its own, over the bodies
of :mod:`benchmarks.recommend_throughput` (``observations(64, seed=5)``), after a pass that
fills the cache (every measured answer is checked to be ``source: "cache"``). A round is
``--reps`` passes over the bodies, timed with ``time.process_time()``: the CPU the worker
spent, which another job on the machine disturbs far less than it does a wall-clock
throughput (run it under ``nice`` beside one all the same). The figure is the median over
rounds, in microseconds per request.

Given several checkouts (``--tree``, each with its own ``oracle_service``), their workers run
side by side and take their rounds in turn, in an order that alternates from round to round,
so that a drift of the machine's speed falls on all of them alike; each is reported with its
median difference from the first one, round by round. For an older commit::

    git worktree add /tmp/wt-old <commit>
    nice -n 19 .venv/bin/python -m benchmarks.recommend_cpu --tree /tmp/wt-old --tree .

``--loop uvloop`` runs the workers on uvloop, the event loop ``python -m oracle_service`` runs
on (uvicorn takes it when it is installed); the default is asyncio's own loop, that of the
figures in BENCHMARKS.md before 2026-12-24 17:00 UTC. Timers, tasks and futures cost less on
uvloop, so what the loop does per request weighs less there.

Nothing is written unless ``--json`` names a file. The workers, their rounds and their
protocol are :mod:`benchmarks._checkouts`.
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import MutableMapping
from pathlib import Path
from typing import Any

if __spec__ is None:  # a checkout's worker, this file run as a script: see benchmarks._checkouts
    import _checkouts
else:
    from benchmarks import _checkouts

ROOT = Path(__file__).resolve().parent.parent


def _worker(bodies_file: Path, loop: str) -> None:
    """Serve the app of the ``oracle_service`` on ``sys.path``: ``measure N`` on stdin times N
    passes over the bodies and answers the CPU microseconds per request on stdout."""
    from oracle_service.settings import Settings

    create_app = _checkouts.create_app()
    bodies = [line.encode() for line in bodies_file.read_text().splitlines()]
    with tempfile.TemporaryDirectory(prefix="bench-recommend-cpu-") as work:
        settings = Settings(chain=["cache", "heuristic"], cache_dir=Path(work) / "cache")
        app = create_app(settings)

        async def post(body: bytes) -> list[MutableMapping[str, Any]]:
            scope = {
                "type": "http",
                "asgi": {"version": "3.0"},
                "http_version": "1.1",
                "method": "POST",
                "scheme": "http",
                "path": "/recommend",
                "raw_path": b"/recommend",
                "root_path": "",
                "query_string": b"",
                "server": ("127.0.0.1", 8000),
                "client": ("127.0.0.1", 50000),
                "headers": [
                    (b"host", b"127.0.0.1:8000"),
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
            sent = False

            async def receive() -> dict[str, Any]:
                nonlocal sent
                if not sent:
                    sent = True
                    return {"type": "http.request", "body": body, "more_body": False}
                await asyncio.Event().wait()  # the client stays: nothing more to receive
                raise AssertionError("unreachable")

            messages: list[MutableMapping[str, Any]] = []

            async def send(message: MutableMapping[str, Any]) -> None:
                messages.append(message)

            await app(scope, receive, send)
            return messages

        async def serve() -> None:
            async with app.router.lifespan_context(app):
                for body in bodies:  # fill the cache
                    await post(body)
                for body in bodies:
                    start, answer = await post(body)
                    source = json.loads(answer["body"]).get("source")
                    if start["status"] != 200 or source != "cache":
                        raise RuntimeError(f"not a cached answer: {start['status']} {source}")

                async def one_pass() -> None:
                    for body in bodies:
                        await post(body)

                await _checkouts.serve(
                    lambda passes: _checkouts.cpu_us(one_pass, passes, len(bodies))
                )

        if loop == "uvloop":
            import uvloop

            uvloop.run(serve())
        else:
            asyncio.run(serve())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--tree", type=Path, action="append", default=None,
        help="a checkout whose oracle_service is measured (repeatable; default: this one)",
    )  # fmt: skip
    parser.add_argument("--rounds", type=int, default=20, help="timed rounds per checkout")
    parser.add_argument("--reps", type=int, default=5, help="passes over the bodies a round")
    parser.add_argument("--bodies", type=int, default=64, help="distinct observations cycled")
    parser.add_argument(
        "--loop", choices=("asyncio", "uvloop"), default="asyncio",
        help="the workers' event loop (default %(default)s; the oracle's server runs on uvloop)",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker is not None:
        _worker(args.worker, args.loop)
        return 0

    from benchmarks._util import observations

    trees = [tree.resolve() for tree in args.tree or [ROOT]]
    with tempfile.TemporaryDirectory(prefix="bench-recommend-cpu-") as work:
        bodies_file = Path(work) / "bodies.ndjson"
        bodies = observations(args.bodies, seed=5)
        bodies_file.write_text("".join(json.dumps(b, separators=(",", ":")) + "\n" for b in bodies))
        worker_args = ["--worker", str(bodies_file), "--loop", args.loop]
        with _checkouts.started(Path(__file__).resolve(), trees, worker_args, wait_s=30) as workers:
            measures = [functools.partial(worker.measure, args.reps) for worker in workers]
            spent: list[list[float]] = _checkouts.in_turn(measures, args.rounds)
        packages = [worker.package for worker in workers]

    first = spent[0]
    report: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d"),
        "cpus": os.cpu_count(),
        "loop": args.loop,
        "bodies": args.bodies,
        "rounds": args.rounds,
        "requests_per_round": args.reps * args.bodies,
        "trees": [],
    }
    for tree, package, values in zip(trees, packages, spent, strict=True):
        difference = statistics.median(v - f for v, f in zip(values, first, strict=True))
        report["trees"].append(
            {
                "tree": str(tree),
                "oracle_service": package,
                "cpu_us_per_request": round(statistics.median(values), 2),
                "cpu_us_per_request_min": round(min(values), 2),
                "vs_first_us": round(difference, 2),
                "vs_first_percent": round(100.0 * difference / statistics.median(first), 1),
                "by_round": [round(v, 2) for v in values],
            }
        )
    print(json.dumps(report, indent=2))
    for entry in report["trees"]:
        print(
            f"{entry['tree']}: {entry['cpu_us_per_request']:.1f} us CPU per cached /recommend"
            f" (median of {args.rounds} rounds, {args.loop} loop; {entry['vs_first_us']:+.1f} us,"
            f" {entry['vs_first_percent']:+.1f} % vs the first)"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
