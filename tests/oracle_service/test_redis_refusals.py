"""A Redis that answers but refuses to write (issue 27, item 1): full memory, a read-only replica.

Redis says "not now" with an error code (``OOM``, ``READONLY``, ``MISCONF``, ...), which
redis-py 8 turns into exception classes whose message no longer starts with the code. A refusal
is a store that cannot take the write now: the routes that need the store answer 503 with
``Retry-After``, budgeted LLM calls fail closed, an answer already paid for still reaches its
client and every cache that can take it, and the replica says so once, not once a request.

Everything here is real: ``redis-server`` made full (``maxmemory 1mb``, ``noeviction``, over a
2 MB value) or read-only (``REPLICAOF`` a port where no Redis listens), oracle processes with
``ORACLE_STORE``, and the wire-level fake Anthropic server, whose counters are the truth.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis
from redis._parsers.base import BaseParser

from fakes import FakeAnthropic
from oracle_service.budget.redis import RedisBudgetLedger
from oracle_service.errors import StoreRefused, StoreUnavailable
from oracle_service.store.connection import RedisStore
from oracle_service.store.health import StoreHealth, refusal
from tests.conftest import OracleProcess
from tests.helpers.llm import DECIDE, claude_env
from tests.helpers.processes import free_port
from tests.helpers.servers import RedisServer
from tests.oracle_service.test_replicas import (
    assert_ledger_is_the_fakes,
    observations,
    settled_budget,
    start_replicas,
)

pytestmark = pytest.mark.integration
ADMIN = {"X-Admin-Key": "adm"}


def fill(url: str) -> None:
    """Memory over ``maxmemory`` with ``noeviction``: every write is refused with ``OOM``."""
    client = redis.Redis.from_url(url)
    client.set("filler", b"x" * 2_000_000)
    client.config_set("maxmemory-policy", "noeviction")
    client.config_set("maxmemory", "1mb")
    client.close()


def make_read_only(url: str) -> None:
    """A replica of a master that does not exist: reads answer, writes get ``READONLY``."""
    client = redis.Redis.from_url(url)
    client.replicaof("127.0.0.1", free_port())
    client.close()


def recover(url: str) -> None:
    client = redis.Redis.from_url(url)
    client.config_set("maxmemory", "0")
    client.replicaof("NO", "ONE")
    client.close()


REFUSALS: dict[str, Callable[[str], None]] = {"full": fill, "read-only": make_read_only}


@pytest.mark.parametrize(
    "code",
    ["OOM", "READONLY", "TRYAGAIN", "MASTERDOWN", "LOADING", "MISCONF", "NOREPLICAS", "BUSY"],
)
def test_every_not_now_reply_is_a_refusal_whatever_class_redis_py_makes_of_it(code):
    exc = BaseParser.parse_error(f"{code} the server's own words")  # what redis-py raises
    assert isinstance(exc, redis.RedisError)
    assert refusal(exc) == code


@pytest.mark.parametrize("reply", ["WRONGTYPE Operation against a key", "ERR syntax error"])
def test_a_fault_of_the_command_is_no_refusal(reply):
    assert refusal(BaseParser.parse_error(reply)) is None


def test_a_flapping_store_is_said_twice_a_minute_at_most_and_a_long_trouble_still_is(caplog):
    now = [1000.0]
    health = StoreHealth("redis at x", retry_interval=0.5, clock=lambda: now[0])
    oom = BaseParser.parse_error("OOM command not allowed when used memory > 'maxmemory'.")
    gone = redis.ConnectionError("Connection refused")
    with caplog.at_level("WARNING"):
        for _ in range(100):  # refused, taken, refused, ... within a minute
            assert isinstance(health.failed("a write", oom), StoreRefused)
            health.probed()
            now[0] += 0.1
        assert len(caplog.records) == 2  # the first refusal and its end
        failed = health.failed("a write", gone)  # away now, in the same minute: held back
        assert type(failed) is StoreUnavailable and "unreachable" in str(failed)
        assert len(caplog.records) == 2
        now[0] += 60.0
        health.failed("a write", gone)  # still away a minute later: said, with the count
        assert len(caplog.records) == 3 and "99 more times" in caplog.records[2].getMessage()
        health.failed("a write", gone)
        health.answered()
        assert len(caplog.records) == 4 and "again" in caplog.records[3].getMessage()
    wrong = BaseParser.parse_error("WRONGTYPE Operation against a key")
    assert health.failed("a write", wrong) is wrong and health.problem is None  # a bug, raised


@pytest.mark.parametrize("how", sorted(REFUSALS))
def test_a_refusing_redis_refuses_writes_answers_reads_and_is_said_once(redis_server, how, caplog):
    async def body() -> None:
        store = RedisStore(redis_server.url, heartbeat_s=1.5)  # a write tried every 0.5 s
        ledger = RedisBudgetLedger(store, limit_calls=10)
        try:
            await store.arun("a write", lambda c: c.set("oracle:probe", "1"))
            REFUSALS[how](redis_server.url)
            with caplog.at_level("WARNING"):
                for _ in range(50):
                    with pytest.raises(StoreRefused, match="a write not done"):
                        await store.arun("a write", lambda c: c.set("oracle:probe", "2"))
                    with pytest.raises(StoreUnavailable):  # budgeted calls fail closed
                        await ledger.reserve(0.01)
                    with pytest.raises(StoreRefused):
                        await ledger.state()  # its sweep writes: a 503 on GET /budget
                    # Reads and deletions still answer, and do not make it look writable again.
                    assert await store.arun("a read", lambda c: c.get("oracle:probe")) == "1"
                    with contextlib.suppress(StoreRefused):  # a full memory takes deletions
                        await store.arun("a deletion", lambda c: c.delete("oracle:nothing"))
                    await asyncio.sleep(0.01)
                assert store.error is not None and "refuses writes" in store.error
                recover(redis_server.url)
                deadline = time.monotonic() + 5
                while store.error is not None:  # a probe finds it writable again
                    assert time.monotonic() < deadline, store.error
                    await asyncio.sleep(0.05)
            lines = [r.getMessage() for r in caplog.records if r.name.startswith("oracle_service")]
            assert len(lines) == 2, lines  # one when it starts refusing, one when it takes writes
            assert "refuses writes now" in lines[0] and "takes writes again" in lines[1]
            assert await ledger.reserve(0.01) is not None
            assert (await ledger.state()).calls == 0  # the refused reservations left nothing
        finally:
            await ledger.aclose()
            await store.aclose()

    asyncio.run(body())


def _llm_env(redis_url: str, fake: FakeAnthropic, **extra: str) -> dict[str, str]:
    return claude_env(
        fake, ORACLE_STORE=redis_url, ORACLE_ADMIN_KEY="adm", ORACLE_BUDGET_CALLS="100", **extra
    )


def _lines(path: Path) -> int:
    return len(path.read_text(errors="replace").splitlines())


def _refused_everywhere_but_answered(
    url: str, fake: FakeAnthropic, log: Path, speed: float
) -> None:
    """Every route that writes to the store answers 503 with ``Retry-After``, the others
    answer, the LLM is not asked (fail closed), and the replica says nothing per request."""
    before, calls = _lines(log), fake.calls
    with httpx.Client(base_url=url) as http:  # one client for the 50 requests
        for i in range(8):
            for r in (
                http.get("/budget"),
                http.put("/budget", json={"limit_calls": 50}, headers=ADMIN),
                http.put("/backend", json={"chain": ["heuristic"]}, headers=ADMIN),
                http.post("/label", json={"items": observations(1, speed + i)}),
            ):
                assert r.status_code == 503, (r.request.url, r.status_code, r.text)
                assert int(r.headers["Retry-After"]) >= 1
            assert http.get("/backend").status_code == 200  # reads still answer
            r = http.post("/recommend", json=observations(1, speed + 0.5 + i)[0])
            assert r.status_code == 200 and r.json()["source"] == "heuristic", r.text
        ready = http.get("/ready")  # ready, degraded, and why (once a write was refused)
    assert fake.calls == calls  # budgeted calls fail closed: nothing the ledger lacks
    assert ready.status_code == 200 and "refuses writes" in ready.json()["store"], ready.text
    assert _lines(log) - before <= 2, log.read_text()[-3000:]  # 32 refusals: said once


def _recovered(url: str, fake: FakeAnthropic, speed: float) -> None:
    deadline = time.monotonic() + 10
    with httpx.Client(base_url=url) as http:  # one client for the polls
        while http.get("/budget").status_code != 200:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        while not http.get("/ready").json()["store"].endswith(" answers"):
            assert time.monotonic() < deadline  # a probe after a command finds it taking writes
            time.sleep(0.1)
        calls = fake.calls
        r = http.post("/recommend", json=observations(1, speed)[0])
    assert r.json()["source"] == "claude" and fake.calls == calls + 1


@pytest.mark.slow  # Redis and an oracle process
def test_a_replica_starts_on_a_full_redis_and_answers_503_never_500_full_or_read_only(tmp_path):
    server = RedisServer(tmp_path / "redis").start()
    try:
        fill(server.url)  # before the replica starts (issue 27: it did not start at all)
        with FakeAnthropic(answer=DECIDE) as fake:
            log = tmp_path / "oracle.log"
            env = {**_llm_env(server.url, fake), "ORACLE_CACHE_DIR": str(tmp_path / "c")}
            replica = OracleProcess(env, log).start(timeout=60)  # ready: started, degraded
            try:
                _refused_everywhere_but_answered(replica.url, fake, log, speed=30.0)
                recover(server.url)
                _recovered(replica.url, fake, speed=10.0)
                make_read_only(server.url)  # and a Redis turned read-only under it
                _refused_everywhere_but_answered(replica.url, fake, log, speed=20.0)
                recover(server.url)
                _recovered(replica.url, fake, speed=12.0)
                assert "Traceback" not in log.read_text()
            finally:
                replica.stop()
    finally:
        server.stop()


@pytest.mark.slow  # Redis and oracle processes
def test_memory_filling_mid_calls_delivers_every_paid_answer_and_pays_none_twice(tmp_path):
    """Two replicas, 12 prompts each asked on both, memory full while the 12 calls are out."""
    server = RedisServer(tmp_path / "redis").start()
    try:
        with FakeAnthropic(answer=DECIDE, latency=1.5) as fake:
            env = _llm_env(server.url, fake, ORACLE_LLM_CONCURRENCY="16")
            replicas = start_replicas(tmp_path, 2, env)
            urls = [s.url for s in replicas]
            try:
                prompts = observations(12, speed=29.0)
                bodies = [b for b in prompts for _ in urls]  # each prompt on both replicas
                out: list[httpx.Response | Exception] = []
                asking = threading.Thread(target=lambda: out.extend(_burst(urls, bodies)))
                asking.start()
                deadline = time.monotonic() + 20
                while fake.calls < len(prompts):  # every call out, none answered yet
                    assert time.monotonic() < deadline, fake.calls
                    time.sleep(0.01)
                fill(server.url)
                asking.join()
                codes = [r.status_code if isinstance(r, httpx.Response) else repr(r) for r in out]
                assert codes == [200] * len(bodies)
                paid = [req["messages"][0]["content"] for req in fake.requests]
                assert fake.ok_calls == len(prompts) and len(set(map(str, paid))) == len(paid)
                answers = [r.json() for r in out]
                delivered = {a["prompt_id"] for a in answers if a["source"] == "claude"}
                assert len(delivered) == len(prompts), answers  # every paid answer reached one
                # Each replica kept what it was answered in its own caches: asked again while
                # Redis still refuses, its paid prompts are the cache's, at no further cost.
                again = _burst(urls, bodies)
                mine = [
                    r.json()["source"]
                    for r, a in zip(again, answers, strict=True)
                    if a["source"] == "claude"
                ]
                assert mine == ["cache"] * len(mine)
                assert fake.calls == len(prompts)
                recover(server.url)
                budget = settled_budget(urls[1])  # the settlements kept while refused arrive
                assert_ledger_is_the_fakes(budget, fake)
                assert budget["calls"] == len(delivered)  # ledger = provider = delivered
                # The held-back answers reach the shared cache: every prompt, on every replica.
                deadline = time.monotonic() + 10
                while True:
                    sources = {r.json()["source"] for r in _burst(urls, bodies)}
                    if sources == {"cache"}:
                        break
                    assert time.monotonic() < deadline, sources
                    time.sleep(0.2)
                assert fake.calls == len(prompts)  # no prompt paid twice
                for s in replicas:
                    assert "Traceback" not in s.log_path.read_text(), s.log()
            finally:
                for s in replicas:
                    s.stop()
    finally:
        server.stop()


def _burst(urls: list[str], bodies: list[dict[str, Any]]) -> list[httpx.Response | Exception]:
    """Every body posted at once, item ``i`` to replica ``i % len(urls)``."""
    from tests.oracle_service.test_replicas import burst

    return burst(urls, bodies)
