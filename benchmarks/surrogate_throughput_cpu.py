"""CPU time per observation of ``/recommend/batch`` on the surrogate tier, in process, through the
service's real ASGI app: what :mod:`benchmarks.surrogate_throughput` measures over HTTP with
wrk, without the sockets, so that checkouts can be compared on a busy machine.

Each checkout (``--tree``) gets a worker process of its own with its app (``create_app``, the
model loaded from ``--model``, its lifespan run) called with raw ASGI messages, over the same
bodies as the HTTP benchmark (``observations(batch * batches, seed=17, last_action=None)``, in
batches of 256). A round times ``--reps`` passes over the bodies with ``time.process_time()``
(the worker's CPU, its thread pool's included: large bodies are validated there), first on
chain ``surrogate,heuristic`` at threshold 0 (every answer is checked to be the surrogate's),
then on chain ``heuristic``. The workers take their rounds in turn, in an order that alternates
from round to round; the figures are medians over rounds, each checkout's difference from the
first one taken round by round::

    git worktree add /tmp/wt-old <commit>
    nice -n 19 .venv/bin/python -m benchmarks.surrogate_throughput_cpu --model M.skops \\
        --tree /tmp/wt-old --tree .

Without ``--model`` a model is fitted first, as the HTTP benchmark fits one (3,000 labels);
``--bodies`` reuses an ndjson file of bodies (one a line) instead of driving highway-env for
new ones.
Nothing is written unless ``--json`` names a file. The workers, their rounds and their protocol
are :mod:`benchmarks._checkouts`.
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
ADMIN = "bench-admin"
CHAINS = {"surrogate": ["surrogate", "heuristic"], "heuristic": ["heuristic"]}


def _worker(bodies_file: Path, model: Path) -> None:
    """Serve the app of the ``oracle_service`` on ``sys.path``: ``measure N`` on stdin times N
    passes over the bodies on each chain and answers a JSON line of CPU microseconds per
    observation by chain."""
    from oracle_service.settings import Settings

    create_app = _checkouts.create_app()
    bodies = [line.encode() for line in bodies_file.read_text().splitlines()]
    items = len(json.loads(bodies[0])["items"])
    with tempfile.TemporaryDirectory(prefix="bench-surrogate-cpu-") as work:
        settings = Settings.model_validate(
            {
                "chain": "surrogate,heuristic",
                "cache_dir": Path(work) / "cache",
                "surrogate_path": model,
                "surrogate_min_confidence": 0.0,
                "admin_key": ADMIN,
            }
        )
        app = create_app(settings)

        async def call(method: str, path: str, body: bytes) -> tuple[int, bytes]:
            scope = {
                "type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
                "method": method, "scheme": "http", "path": path, "raw_path": path.encode(),
                "root_path": "", "query_string": b"", "server": ("127.0.0.1", 8000),
                "client": ("127.0.0.1", 50000),
                "headers": [
                    (b"host", b"127.0.0.1:8000"), (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()), (b"x-admin-key", ADMIN.encode()),
                ],
            }  # fmt: skip
            sent = False

            async def receive() -> dict[str, Any]:
                nonlocal sent
                if not sent:
                    sent = True
                    return {"type": "http.request", "body": body, "more_body": False}
                await asyncio.Event().wait()  # the client stays: nothing more to receive
                raise RuntimeError("unreachable")

            messages: list[MutableMapping[str, Any]] = []

            async def send(message: MutableMapping[str, Any]) -> None:
                messages.append(message)

            await app(scope, receive, send)
            answer = b"".join(m.get("body", b"") for m in messages[1:])
            return messages[0]["status"], answer

        async def use(chain: list[str]) -> None:
            put = json.dumps({"chain": chain, "surrogate_min_confidence": 0.0}).encode()
            status, answer = await call("PUT", "/backend", put)
            if status != 200:
                raise RuntimeError(f"PUT /backend: {status} {answer[:200]!r}")

        async def serve() -> None:
            async with app.router.lifespan_context(app):
                for name, chain in CHAINS.items():
                    await use(chain)
                    for body in bodies:  # warm up, and check who answers
                        status, answer = await call("POST", "/recommend/batch", body)
                        sources = {item["source"] for item in json.loads(answer)["items"]}
                        if status != 200 or (name == "surrogate" and sources != {"surrogate"}):
                            raise RuntimeError(f"{name}: {status}, answered by {sources}")

                async def one_pass() -> None:
                    for body in bodies:
                        await call("POST", "/recommend/batch", body)

                async def measure(passes: int) -> dict[str, float]:
                    spent: dict[str, float] = {}
                    for name, chain in CHAINS.items():
                        await use(chain)
                        spent[name] = await _checkouts.cpu_us(one_pass, passes, len(bodies) * items)
                    return spent

                await _checkouts.serve(measure)

        asyncio.run(serve())


def _measure(worker: _checkouts.Worker, reps: int) -> dict[str, float]:
    return {name: float(us) for name, us in worker.measure(reps).items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--tree", type=Path, action="append", default=None,
        help="a checkout whose oracle_service is measured (repeatable; default: this one)",
    )  # fmt: skip
    parser.add_argument("--model", type=Path, default=None, help="a surrogate model file")
    parser.add_argument("--samples", type=int, default=3000, help="labels to fit one on")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--batches", type=int, default=8, help="distinct batch bodies cycled")
    parser.add_argument(
        "--bodies", type=Path, default=None,
        help="an ndjson file of bodies (one JSON body a line) instead of new ones",
    )  # fmt: skip
    parser.add_argument("--rounds", type=int, default=10, help="timed rounds per checkout")
    parser.add_argument("--reps", type=int, default=2, help="passes over the bodies a round")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker is not None:
        _worker(args.worker, args.model)
        return 0

    from benchmarks._util import observations
    from benchmarks.surrogate_throughput import make_model

    trees = [tree.resolve() for tree in args.tree or [ROOT]]
    with tempfile.TemporaryDirectory(prefix="bench-surrogate-cpu-") as work:
        fit = argparse.Namespace(model=args.model, data=None, samples=args.samples)
        model = make_model(fit, Path(work)).resolve()
        bodies_file = Path(work) / "bodies.ndjson"
        if args.bodies is not None:
            bodies_file = args.bodies.resolve()
        else:
            items = observations(args.batch * args.batches, seed=17, last_action=None)
            bodies_file.write_text(
                "".join(
                    json.dumps({"items": items[i * args.batch : (i + 1) * args.batch]}) + "\n"
                    for i in range(args.batches)
                )
            )
        worker_args = ["--worker", str(bodies_file), "--model", str(model)]
        with _checkouts.started(Path(__file__).resolve(), trees, worker_args, wait_s=60) as workers:
            measures = [functools.partial(_measure, worker, args.reps) for worker in workers]
            spent: list[list[dict[str, float]]] = _checkouts.in_turn(measures, args.rounds)
        packages = [worker.package for worker in workers]

    report: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d"),
        "cpus": os.cpu_count(),
        "batch": args.batch,
        "rounds": args.rounds,
        "observations_per_round": args.reps * args.batches * args.batch,
        "trees": [],
    }
    for tree, package, values in zip(trees, packages, spent, strict=True):
        entry: dict[str, Any] = {"tree": str(tree), "oracle_service": package}
        for name in CHAINS:
            mine = [v[name] for v in values]
            first = [v[name] for v in spent[0]]
            entry[name] = {
                "cpu_us_per_obs": round(statistics.median(mine), 2),
                "obs_per_cpu_s": round(1e6 / statistics.median(mine)),
                "vs_first": round(
                    statistics.median(m / f for m, f in zip(mine, first, strict=True)), 3
                ),
                "by_round": [round(v, 2) for v in mine],
            }
        entry["surrogate_vs_heuristic"] = round(
            statistics.median(v["heuristic"] / v["surrogate"] for v in values), 3
        )
        report["trees"].append(entry)
    print(json.dumps(report, indent=2))
    for entry in report["trees"]:
        s = entry["surrogate"]
        print(
            f"{entry['tree']}: {s['cpu_us_per_obs']:.1f} us CPU per observation on the surrogate"
            f" tier ({s['obs_per_cpu_s']} obs per CPU second; x{s['vs_first']:.2f} of the first"
            f" tree's CPU), {entry['surrogate_vs_heuristic']:.2f} x the heuristic chain's rate"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
