"""Latency of cached ``/recommend`` while ``/label`` jobs run, and the jobs' rate meanwhile.

One real oracle process (chain ``cache,heuristic``, its cache warmed with the request bodies),
and, in this process, 8 clients sending a steady 200 req/s in all of cached ``/recommend``
(open loop: each request leaves at its scheduled time whatever the earlier ones did, and its
latency runs from that time, so a stalled server cannot hide behind clients that wait). In
order, in one run:

1. **idle**: the load alone for ``--duration`` seconds: the idle p99;
2. **standalone**: ``--items`` heuristic items submitted as several ``/label`` jobs, each body
   under the server's body limit, without the load: the jobs' standalone rate (items/s from the
   first submission to the last job done);
3. **loaded**: as many other items (other scenes: nothing comes from the cache) submitted the
   same way while the load runs: the p99 while they are labeled (after the last submission
   answered, until the last job is done), the p99 while they are submitted (the server parses
   their bodies), the p99 of the whole window (first submission to last job done), and the
   jobs' rate.

Targets (issue 13, A2): loaded p99 <= 3x idle p99; loaded rate >= 50% of standalone.

    .venv/bin/python -m benchmarks.label_latency [--items 100000] [--duration 20]
    .venv/bin/python -m benchmarks.label_latency --items 20000 --duration 10   # smoke run
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from benchmarks._util import observations, save_result, wait_ready
from common.processes import free_port, stop
from trainer.oracle_process import spawn

CLIENTS = 8
RATE = 200.0  # [req/s] all clients together
BODY_LIMIT = 4 * 1024 * 1024  # [bytes] the server's default ORACLE_MAX_BODY_BYTES


def random_scenes(n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` highway observations with four other vehicles placed at random on a 4-lane road
    (cheap to make, and nearly all of them distinct prompts)."""
    rng = random.Random(seed)
    items = []
    for _ in range(n):
        lane = rng.randint(0, 3)
        ego = [1.0, 100.0, 4.0 * lane, rng.uniform(20, 30), 0.0]
        others = [
            [1.0, rng.uniform(-60, 60), 4.0 * (rng.randint(0, 3) - lane), rng.uniform(-8, 8), 0.0]
            for _ in range(4)
        ]
        items.append({"env": "highway", "kinematics": [ego, *others]})
    return items


def job_bodies(items: list[dict[str, Any]], limit: int = BODY_LIMIT) -> list[bytes]:
    """``POST /label`` bodies of the heuristic, each under ``limit`` (with a 10% margin)."""
    per_item = len(json.dumps(items[:100]).encode()) / min(len(items), 100)
    size = max(1, int(0.9 * limit / per_item))
    return [
        json.dumps({"items": items[i : i + size], "backend": "heuristic"}).encode()
        for i in range(0, len(items), size)
    ]


class _Connection:
    """One keep-alive HTTP/1.1 connection, spoken by hand: a Python client must cost far less
    per request than the server, or it measures itself (httpx costs about a millisecond)."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    @classmethod
    async def open(cls, host: str, port: int) -> _Connection:
        return cls(*await asyncio.open_connection(host, port))

    async def post(self, request: bytes) -> tuple[bool, bytes]:
        """Send a ready-made request; (status is 200, body)."""
        self.writer.write(request)
        head = await self.reader.readuntil(b"\r\n\r\n")
        length = 0
        for line in head.split(b"\r\n"):
            if line[:15].lower() == b"content-length:":
                length = int(line[15:])
        body = await self.reader.readexactly(length)
        return head.startswith(b"HTTP/1.1 200"), body

    def close(self) -> None:
        self.writer.close()


class Load:
    """8 open-loop clients of cached ``/recommend``; latencies recorded with their send time.
    A client whose connections are all busy opens another, so a slow answer delays no other
    request."""

    def __init__(self, url: str, bodies: list[bytes]) -> None:
        self.host, port = url.removeprefix("http://").split(":")
        self.port = int(port)
        self.requests = [
            b"POST /recommend HTTP/1.1\r\nHost: oracle\r\nContent-Type: application/json\r\n"
            + f"Content-Length: {len(body)}\r\n\r\n".encode()
            + body
            for body in bodies
        ]
        self.samples: list[tuple[float, float]] = []  # (scheduled time, latency [s])
        self.errors: dict[str, int] = {}  # by kind
        self._stop = asyncio.Event()

    async def _one(self, idle: list[_Connection], request: bytes, scheduled: float) -> None:
        reused = bool(idle)
        connection = idle.pop() if idle else await _Connection.open(self.host, self.port)
        try:
            try:
                ok, body = await connection.post(request)
            except asyncio.IncompleteReadError as exc:
                if not reused or exc.partial:
                    raise
                # The server closed a connection left idle past its keep-alive timeout before
                # it saw the request: ask again on a new one, as HTTP clients do.
                connection.close()
                connection = await _Connection.open(self.host, self.port)
                ok, body = await connection.post(request)
        except (OSError, asyncio.IncompleteReadError, ValueError) as exc:
            connection.close()
            self._error(type(exc).__name__)
            return
        self.samples.append((scheduled, time.perf_counter() - scheduled))
        if not ok:
            self._error("not 200: " + body[:120].decode(errors="replace"))
        elif b'"source":"cache"' not in body:
            self._error("not from the cache")
        idle.append(connection)

    def _error(self, kind: str) -> None:
        self.errors[kind] = self.errors.get(kind, 0) + 1

    async def _client(self, index: int, start: float) -> None:
        period = CLIENTS / RATE
        idle: list[_Connection] = []
        tasks: set[asyncio.Task[None]] = set()
        k = 0
        while not self._stop.is_set():
            scheduled = start + (k + index / CLIENTS) * period
            await asyncio.sleep(max(0.0, scheduled - time.perf_counter()))
            request = self.requests[(k * CLIENTS + index) % len(self.requests)]
            task = asyncio.create_task(self._one(idle, request, scheduled))
            tasks.add(task)
            task.add_done_callback(tasks.discard)
            k += 1
        await asyncio.gather(*tasks)
        for connection in idle:
            connection.close()

    async def run(self) -> None:
        start = time.perf_counter() + 0.1
        await asyncio.gather(*(self._client(i, start) for i in range(CLIENTS)))

    def stop(self) -> None:
        self._stop.set()

    def between(self, t0: float, t1: float) -> list[float]:
        return [latency for at, latency in self.samples if t0 <= at < t1]


JSON = {"content-type": "application/json"}


def percentiles(latencies: list[float]) -> dict[str, float]:
    if len(latencies) < 2:
        return {"n": len(latencies)}
    q = statistics.quantiles(latencies, n=100)
    return {
        "n": len(latencies),
        "p50_ms": round(q[49] * 1000, 2),
        "p99_ms": round(q[98] * 1000, 2),
        "max_ms": round(max(latencies) * 1000, 2),
    }


async def label(url: str, bodies: list[bytes]) -> tuple[float, float, float, int]:
    """Submit the jobs one after the other and wait for all: (first submission, last submission
    answered, last job done) as perf_counter times, and the items labeled."""
    async with httpx.AsyncClient(base_url=url, timeout=120) as http:
        first = time.perf_counter()
        jobs = []
        for body in bodies:
            response = await http.post("/label", content=body, headers=JSON)
            response.raise_for_status()
            jobs.append(response.json()["job_id"])
        submitted = time.perf_counter()
        done = 0
        for job_id in jobs:
            while (status := (await http.get(f"/label/{job_id}")).json())["state"] == "running":
                await asyncio.sleep(0.1)
            if status["state"] != "done" or status["failed"]:
                raise RuntimeError(f"label job {job_id} ended {status}")
            done += status["done"]
        return first, submitted, time.perf_counter(), done


async def measure(url: str, args: argparse.Namespace, cached: list[bytes]) -> dict[str, Any]:
    # Every body made before anything is timed, and kept out of the collector's passes: a
    # client that builds 100,000 scenes or runs a full collection mid-phase measures itself.
    standalone_bodies = job_bodies(random_scenes(args.items, seed=1))
    loaded_bodies = job_bodies(random_scenes(args.items, seed=2))
    gc.collect()
    gc.freeze()
    load = Load(url, cached)
    runner = asyncio.create_task(load.run())
    t0 = time.perf_counter()
    await asyncio.sleep(args.duration)
    idle = load.between(t0 + 1.0, time.perf_counter())  # the first second warms the clients
    load.stop()
    await runner

    first, _, end, done = await label(url, standalone_bodies)
    standalone_rate = done / (end - first)

    load = Load(url, cached)
    runner = asyncio.create_task(load.run())
    await asyncio.sleep(1.0)
    first, submitted, end, done = await label(url, loaded_bodies)
    load.stop()
    await runner
    loaded_rate = done / (end - first)
    idle_p, labeling_p = percentiles(idle), percentiles(load.between(submitted, end))
    return {
        "items": args.items,
        "jobs": len(standalone_bodies),
        "clients": CLIENTS,
        "rate_req_per_s": RATE,
        "idle": idle_p,
        "labeling": labeling_p,
        "submitting": percentiles(load.between(first, submitted)),
        "whole": (whole := percentiles(load.between(first, end))),
        "whole_p99_ratio": round(whole["p99_ms"] / idle_p["p99_ms"], 2),
        "errors": sum(load.errors.values()),
        "errors_by_kind": load.errors,
        "p99_ratio": round(labeling_p["p99_ms"] / idle_p["p99_ms"], 2),
        "standalone_items_per_s": round(standalone_rate),
        "loaded_items_per_s": round(loaded_rate),
        "rate_ratio": round(loaded_rate / standalone_rate, 3),
        "labeling_window_s": round(end - submitted, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--items", type=int, default=100_000, help="heuristic items per phase")
    parser.add_argument("--duration", type=float, default=20.0, help="[s] of the idle phase")
    parser.add_argument("--bodies", type=int, default=64, help="distinct cached observations")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)

    cached = [json.dumps(b).encode() for b in observations(args.bodies, seed=5)]
    with tempfile.TemporaryDirectory(prefix="bench-label-") as work:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        with (Path(work) / "oracle.log").open("ab") as log:
            process = spawn(port, Path(work) / "cache", log, "cache,heuristic")
            try:
                wait_ready(url)
                with httpx.Client(base_url=url) as http:  # warm the cache
                    for body in cached:
                        http.post("/recommend", content=body, headers=JSON).raise_for_status()
                report = asyncio.run(measure(url, args, cached))
            finally:
                stop(process)
    print(json.dumps(report, indent=2))
    print(
        f"\ncached /recommend p99 {report['labeling']['p99_ms']} ms while {args.items:,} items are"
        f" labeled vs {report['idle']['p99_ms']} ms idle: {report['p99_ratio']}x (target <= 3);"
        f" jobs at {report['loaded_items_per_s']:,} items/s vs {report['standalone_items_per_s']:,}"
        f" standalone: {report['rate_ratio']:.0%} (target >= 50%); {report['errors']} errors;"
        f" from the first submission to the last job done: p99 {report['whole']['p99_ms']} ms,"
        f" {report['whole_p99_ratio']}x"
    )
    save_result("label_latency", report, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
