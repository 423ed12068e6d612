"""A large ``/label`` job never stalls the hot routes, nor the port's opening after a restart
(real servers on loopback)."""

from __future__ import annotations

import time

import httpx
import pytest

from benchmarks.label_latency import random_scenes
from tests.conftest import highway_obs
from tests.helpers.jobs import submit, wait_done

BIG = 30_000  # items: a job that took the service away for about ten seconds
ENV = {
    "ORACLE_CHAIN": "cache,heuristic",
    "ORACLE_MAX_BODY_BYTES": str(64 * 1024 * 1024),  # one job of BIG items
}
MAX_STALL = 1.0  # [s] slowest /health or cached /recommend allowed while a job runs


def slowest_answer(
    http: httpx.Client, job_id: str, seconds: float, until_done: int | None = None
) -> tuple[float, dict]:
    """Probe /health and a cached /recommend for ``seconds``, or (``until_done``) until the job
    has done that many items, so that a fast machine's job is still running at the end: the
    slowest answer, and the job's status at the end."""
    cached = highway_obs()  # answered once, then from the cache
    slowest = 0.0
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for method, path, body in (("GET", "/health", None), ("POST", "/recommend", cached)):
            start = time.perf_counter()
            response = http.request(method, path, json=body)
            slowest = max(slowest, time.perf_counter() - start)
            assert response.status_code == 200, response.text
        if until_done is not None and http.get(f"/label/{job_id}").json()["done"] >= until_done:
            break
        time.sleep(0.02)
    return slowest, http.get(f"/label/{job_id}").json()


@pytest.mark.serial
def test_hot_routes_answer_while_a_big_heuristic_job_runs(oracle_server):
    server = oracle_server(**ENV)
    with httpx.Client(base_url=server.url, timeout=60) as http:
        job_id = submit(http, random_scenes(BIG, seed=0))
        # Until half the job is done (or 3 s): on a fast machine it takes under 2 s in all.
        slowest, during = slowest_answer(http, job_id, seconds=3.0, until_done=BIG // 2)
        assert slowest < MAX_STALL, f"a hot route took {slowest:.2f}s while the job ran"
        assert during["state"] == "running", "the job ended before the probe: make it bigger"
        assert during["done"] > 0  # the job progresses meanwhile
        status = wait_done(http, job_id, poll=0.2)
    assert (status["state"], status["done"], status["failed"]) == ("done", BIG, 0)


@pytest.mark.serial
def test_the_port_opens_before_a_resumed_big_job_runs(oracle_server):
    first = oracle_server(**ENV)
    with httpx.Client(base_url=first.url, timeout=60) as http:
        job_id = submit(http, random_scenes(BIG, seed=1))
    first.stop(sig="kill")

    start = time.monotonic()
    second = oracle_server(**ENV)  # returns once /ready answers
    opened = time.monotonic() - start
    with httpx.Client(base_url=second.url, timeout=60) as http:
        at_open = http.get(f"/label/{job_id}").json()
        # Probe the hot routes until the resumed job has moved on (its worker process may take
        # seconds to start on a busy machine): they must stay fast all the while.
        slowest, during = slowest_answer(http, job_id, seconds=2.0)
        for _ in range(30):
            if during["done"] > at_open["done"] or during["state"] != "running":
                break
            more, during = slowest_answer(http, job_id, seconds=2.0)
            slowest = max(slowest, more)
        status = wait_done(http, job_id, poll=0.2)
        indexes = [line for line in http.get(f"/label/{job_id}/results").text.splitlines()]
    assert opened < 10.0, f"the port opened {opened:.1f}s after the start"
    assert at_open["state"] == "running" and at_open["done"] < BIG  # it resumes after serving
    assert slowest < MAX_STALL, f"a hot route took {slowest:.2f}s while the job resumed"
    assert during["done"] > at_open["done"]
    assert (status["state"], status["done"], status["failed"]) == ("done", BIG, 0)
    assert len(indexes) == BIG
