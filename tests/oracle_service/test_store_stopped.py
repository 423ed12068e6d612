"""One replica on a Redis that stops answering (issue 28 item 2): nothing on its event loop
waits on Redis.

The test's own redis-server is stopped with SIGSTOP: it keeps its connections and its port, and
answers nothing, as an overloaded or frozen server does (its commands time out instead of being
refused). Meanwhile the replica's ``/health`` and the ``/recommend`` answers held in its memory
cache answer within a second, even while another request waits on Redis; ``/ready`` says the
store is unreachable, and a call that needs the budget fails closed (the LLM is never asked).
On a replica whose ledger, single-flight lock or cache talked to Redis synchronously on the
loop, each ``/health`` waited out those commands' timeouts (4.0 s, measured).
"""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from typing import Any

import httpx
import pytest

from fakes import FakeAnthropic
from oracle_service.store.connection import RedisStore
from tests.conftest import OracleProcess, highway_obs
from tests.helpers.llm import DECIDE, claude_env

pytestmark = [pytest.mark.slow, pytest.mark.integration]  # an oracle process on a redis-server

BOUND_S = 1.0  # the most a /health or a cached /recommend may take while Redis is silent
WATCH_S = 8.0  # [s] how long they are watched (two full timeouts of a Redis command)


@pytest.mark.serial
def test_a_replica_on_a_redis_that_stops_answering_keeps_answering_from_memory(
    tmp_path, redis_server: Any, fake_anthropic: FakeAnthropic
) -> None:
    fake_anthropic.answer = DECIDE
    env = claude_env(
        fake_anthropic, ORACLE_STORE=redis_server.url, ORACLE_CACHE_DIR=str(tmp_path / "cache")
    )
    replica = OracleProcess(env, tmp_path / "oracle.log").start(timeout=90)
    try:
        with httpx.Client(base_url=replica.url, timeout=30) as http:
            cached = highway_obs(speed=24.0)
            first = http.post("/recommend", json=cached).json()
            assert first["source"] == "claude" and fake_anthropic.calls == 1
            assert http.post("/recommend", json=cached).json()["source"] == "cache"
            assert "answers" in http.get("/ready").json()["store"]
            assert redis_server.proc is not None
            redis_server.proc.send_signal(signal.SIGSTOP)  # this test's own server, no other
            try:
                stopped_at = time.monotonic()
                budgeted: list[dict[str, Any]] = []
                waiting = threading.Thread(  # a new prompt: its call waits on Redis meanwhile
                    target=lambda: budgeted.append(
                        http.post("/recommend", json=highway_obs(speed=13.0)).json()
                    )
                )
                waiting.start()
                slowest = {"/health": 0.0, "/recommend": 0.0}
                while time.monotonic() - stopped_at < WATCH_S:
                    for path, call in (
                        ("/health", lambda: http.get("/health")),
                        ("/recommend", lambda: http.post("/recommend", json=cached)),
                    ):
                        start = time.monotonic()
                        response = call()
                        slowest[path] = max(slowest[path], time.monotonic() - start)
                        assert response.status_code == 200, (path, response.text)
                        if path == "/recommend":
                            assert response.json()["source"] == "cache"
                    time.sleep(0.05)
                assert max(slowest.values()) < BOUND_S, slowest
                ready = http.get("/ready")
                assert "unreachable" in (ready.json()["store"] or ""), ready.text
                waiting.join(60)
                (answer,) = budgeted
                # Fail closed: no reservation could be recorded, so the LLM was not asked.
                assert answer["source"] == "heuristic" and answer["fallback"] is True
                assert fake_anthropic.calls == 1
            finally:
                redis_server.proc.send_signal(signal.SIGCONT)
            deadline = time.monotonic() + 15
            while "unreachable" in (http.get("/ready").json()["store"] or ""):
                assert time.monotonic() < deadline, "the store never came back"
                time.sleep(0.1)
    finally:
        replica.stop()


def test_no_synchronous_redis_command_runs_on_an_event_loop(redis_server: Any) -> None:
    """The store's synchronous path (the heartbeat's thread) refuses to run on a loop's thread:
    a store that called it there would hold every request while Redis is slow."""
    store = RedisStore(redis_server.url)
    assert store.run("a read", lambda c: c.get("oracle:nothing")) is None  # a thread: fine

    async def on_the_loop() -> None:
        with pytest.raises(RuntimeError, match="synchronous Redis command on the event loop"):
            store.run("a read", lambda c: c.get("oracle:nothing"))
        await store.aclose()

    asyncio.run(on_the_loop())
