"""The asynchronous teacher and the distillation log with three oracle replicas on one Redis
(issue 16): real ``python -m oracle_service`` processes, a real redis-server, the fake Claude.

The answer cache and the budget ledger are in Redis: each replica has a cache directory of
its own (the product's configuration: replicas on different hosts), except in the distillation
log's test, where the replicas share one (the ``oracle_server`` fixture's default): the log is a
file on a volume every replica shares, by design (docs/guides/replicas.md, "Label jobs, the
teacher's queue and the distillation log").
"""

from __future__ import annotations

import json
import threading
import time

import httpx
import pytest

from fakes import FakeAnthropic
from oracle_service.distill import DistillationLog
from oracle_service.store.connection import connect, key
from tests.conftest import distinct_observations, highway_obs
from tests.helpers.llm import DECIDE, claude_env
from tests.helpers.waits import wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

PACE = 3  # background asks per window, in every replica's settings


def queue_of(url: str) -> dict:
    return httpx.get(f"{url}/budget", timeout=30).json()["queue"]


def wait_until(predicate, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached in time"
        time.sleep(0.05)


def test_three_replicas_ask_once_per_prompt_and_no_faster_than_one(
    oracle_server, redis_server, tmp_path
):
    # The first ask is held 5 s: all nine copies below are in before its answer (on a slow
    # machine a 0.2 s answer could reach the cache first and serve a late copy from it).
    with FakeAnthropic(answer=DECIDE, latency=5.0) as fake:
        env = claude_env(
            fake,
            ORACLE_STORE=redis_server.url,
            ORACLE_CHAIN_MODE="async",
            ORACLE_ASYNC_CALLS_PER_WINDOW=str(PACE),
            ORACLE_ASYNC_WINDOW_S="600",
        )
        # Each its own cache directory: "served from the cache" below is Redis's cache.
        urls = [
            oracle_server(**env, ORACLE_CACHE_DIR=str(tmp_path / f"cache-{i}")).url
            for i in range(3)
        ]

        # One observation sent to every replica, three times each, at once: asked once.
        same = highway_obs(others=[[1.0, 12.0, 0.0, -6.0, 0.0]], last_action="FASTER")

        answers: list[dict] = []

        def send(url: str) -> None:
            for _ in range(3):
                answers.append(httpx.post(f"{url}/recommend", json=same, timeout=30).json())

        threads = [threading.Thread(target=send, args=(url,)) for url in urls]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert len(answers) == 9
        assert all(a["deferred"] and a["source"] == "heuristic" for a in answers), answers
        fake.latency = 0.2
        wait_until(lambda: queue_of(urls[0])["answered"] == 1)
        view = queue_of(urls[1])
        assert fake.calls == 1
        assert view["queued"] == 1 and view["duplicates"] == 8 and view["depth"] == 0
        # The answer reaches the shared cache a moment after the queue counts it (the cache's
        # writes to Redis are deferred; a deferred stand-in is never cached): any replica then
        # serves it, unasked.
        store = connect(redis_server.url)
        wait_for(lambda: store.hlen(key("answers")) == 1, what="the answer in Redis", timeout=30)
        store.close()
        again = httpx.post(f"{urls[2]}/recommend", json=same, timeout=30).json()
        assert again["source"] == "cache" and not again.get("deferred")

        # Twelve distinct observations spread over the three: the window's pace is shared, so
        # two more asks start (three in all), not three per replica.
        for i, body in enumerate(distinct_observations(12)):
            assert httpx.post(f"{urls[i % 3]}/recommend", json=body, timeout=30).json()["deferred"]
        wait_until(lambda: queue_of(urls[0])["answered"] == PACE)
        time.sleep(1.5)  # every replica's worker has looked many times: nothing more starts
        views = [queue_of(url) for url in urls]
        assert fake.calls == PACE
        for view in views:  # the same shared queue, seen from each replica
            assert view["depth"] == 10 and view["calls_in_window"] == PACE
            assert view["asked"] == PACE and view["in_flight"] == 0
        metrics = httpx.get(f"{urls[1]}/metrics", timeout=30).text
        assert "oracle_teacher_queue_depth 10.0" in metrics
        assert f"oracle_teacher_queue_calls_in_window {PACE}.0" in metrics


def test_three_replicas_write_the_distillation_log_with_no_torn_line(
    oracle_server, redis_server, tmp_path
):
    """Ninety distinct prompts at once, thirty a replica: every LLM answer is one whole line
    of the one log on the shared cache directory, none torn, none interleaved."""
    n = 90
    rationale = "The lead vehicle is slower and close. " * 45  # long lines: ~2.5 kB each
    with FakeAnthropic(answer=rationale + "\nFinal decision: SLOWER") as fake:
        env = claude_env(
            fake,
            ORACLE_STORE=redis_server.url,
            ORACLE_LLM_CONCURRENCY="16",
            ORACLE_LLM_MAX_TOKENS="1000",
        )
        urls = [oracle_server(**env).url for _ in range(3)]
        bodies = distinct_observations(n)
        answers: list[dict] = []

        def ask(i: int) -> None:
            response = httpx.post(f"{urls[i % 3]}/recommend", json=bodies[i], timeout=60)
            answers.append(response.json())

        threads = [threading.Thread(target=ask, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert len(answers) == n and {a["source"] for a in answers} == {"claude"}
    path = tmp_path / "cache" / DistillationLog.RELATIVE_PATH
    raw = path.read_bytes()
    lines = raw.split(b"\n")
    assert lines[-1] == b""  # ends with a whole line
    records = [json.loads(line) for line in lines[:-1]]  # each line one JSON object
    assert len(records) == n == fake.ok_calls
    assert all(len(line) > 2000 for line in lines[:-1])
    assert {r["prompt_id"] for r in records} == {a["prompt_id"] for a in answers}
    assert all(r["label"] == "SLOWER" and r["rationale"] == rationale.strip() for r in records)
