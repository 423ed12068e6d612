"""A bounded load on a real server (issue 7): 64 concurrent clients for 20 s, mixed single and
batch requests, cache hits and misses. Zero errors, every request answered, memory steady."""

from __future__ import annotations

import asyncio
import os
import random
import time
from pathlib import Path

import httpx
import pytest

from tests.conftest import distinct_observations

pytestmark = [
    pytest.mark.slow,
    pytest.mark.integration,
    pytest.mark.anyio,
    pytest.mark.serial,
]  # an oracle process under load
CLIENTS = int(os.environ.get("LOAD_CLIENTS", "64"))
SECONDS = float(os.environ.get("LOAD_SECONDS", "20"))


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


async def test_bounded_load_loses_nothing(oracle_server) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    pool = distinct_observations(400)  # half become cache hits as the run goes on
    sent = answered = 0
    errors: list[str] = []
    limits = httpx.Limits(max_connections=CLIENTS, max_keepalive_connections=CLIENTS)

    async def client(http: httpx.AsyncClient, seed: int, deadline: float) -> None:
        nonlocal sent, answered
        rng = random.Random(seed)
        while time.monotonic() < deadline:
            if rng.random() < 0.2:
                items = rng.sample(pool, rng.randint(2, 32))
                sent += len(items)
                r = await http.post("/recommend/batch", json={"items": items})
                if r.status_code == 200 and len(r.json()["items"]) == len(items):
                    answered += len(items)
                else:
                    errors.append(f"batch {r.status_code} {r.text[:200]}")
            else:
                sent += 1
                r = await http.post("/recommend", json=rng.choice(pool))
                if r.status_code == 200 and "action" in r.json():
                    answered += 1
                else:
                    errors.append(f"single {r.status_code} {r.text[:200]}")

    assert server.proc is not None
    async with httpx.AsyncClient(base_url=server.url, timeout=60, limits=limits) as http:
        await client(http, -1, time.monotonic() + 2.0)  # warm-up, then measure memory
        before = rss_kib(server.proc.pid)
        deadline = time.monotonic() + SECONDS
        await asyncio.gather(*(client(http, i, deadline) for i in range(CLIENTS)))
        after = rss_kib(server.proc.pid)
        metrics = (await http.get("/metrics")).text
    print(f"\nload: {sent} observations, {answered} answered, RSS {before} -> {after} KiB")
    assert errors == []
    assert answered == sent and sent > 1000
    # Steady memory: the caches are bounded; allow the memory front and allocator some growth.
    assert after < before * 1.5 + 50_000, (before, after)
    (hits,) = (
        float(line.split()[1])
        for line in metrics.splitlines()
        if line.startswith("oracle_cache_hit_ratio ")
    )
    assert 0.3 < hits < 1.0  # both hits and misses were exercised
