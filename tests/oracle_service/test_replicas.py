"""Three oracle processes on one Redis (issue 16): one budget, one call per prompt, one chain.

Each replica has a cache directory of its own, so whatever they share goes through Redis. The
LLM is the wire-level fake Anthropic server, whose own counters are the truth the ledger is
checked against. The test that kills Redis owns its Redis and its replicas.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from fakes import FakeAnthropic
from tests.conftest import OracleProcess, highway_obs
from tests.helpers.llm import DECIDE, claude_env, fake_cost
from tests.helpers.servers import RedisServer

pytestmark = [pytest.mark.slow, pytest.mark.integration]  # three oracle processes on Redis
ADMIN = {"X-Admin-Key": "adm"}


def observations(n: int, speed: float) -> list[dict[str, Any]]:
    """``n`` observations with distinct prompts, none shared with another ``speed``."""
    return [
        highway_obs(speed=speed, others=[[1.0, 15.0 + 10.0 * i, 0.0, -2.0, 0.0]]) for i in range(n)
    ]


def start_replicas(tmp: Path, n: int, env: dict[str, str]) -> list[OracleProcess]:
    """``n`` oracle processes started side by side, each with its own cache directory."""
    servers = [
        OracleProcess({**env, "ORACLE_CACHE_DIR": str(tmp / f"cache-{i}")}, tmp / f"oracle-{i}.log")
        for i in range(n)
    ]
    errors: list[BaseException] = []

    def start(server: OracleProcess) -> None:
        try:
            server.start(timeout=90)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=start, args=(s,)) for s in servers]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        for s in servers:
            s.stop()
        raise errors[0]
    return servers


def burst(urls: list[str], bodies: list[dict[str, Any]]) -> list[httpx.Response | Exception]:
    """Every body posted at once, item ``i`` to replica ``i % len(urls)``."""
    out: list[httpx.Response | Exception] = [RuntimeError("not sent")] * len(bodies)
    gate = threading.Barrier(len(bodies))
    # One client, shared by the threads (httpx's are thread-safe), a connection for each body
    # (all out at once as before); not httpx.post in each: ~30 ms of CPU to build a client.
    limits = httpx.Limits(max_connections=len(bodies), max_keepalive_connections=len(bodies))
    with httpx.Client(timeout=60, limits=limits) as http:

        def ask(i: int) -> None:
            gate.wait()
            try:
                out[i] = http.post(urls[i % len(urls)] + "/recommend", json=bodies[i])
            except Exception as exc:
                out[i] = exc

        threads = [threading.Thread(target=ask, args=(i,)) for i in range(len(bodies))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    return out


def settled_budget(url: str, timeout: float = 20.0) -> dict[str, Any]:
    """``GET /budget`` once nothing is reserved any more (settlements replayed)."""
    deadline = time.monotonic() + timeout
    with httpx.Client(base_url=url, timeout=10) as http:  # one client for the polls
        while True:
            r = http.get("/budget")
            if r.status_code == 200 and r.json()["reserved_calls"] == 0:
                return r.json()
            assert time.monotonic() < deadline, f"budget not settled: {r.status_code} {r.text}"
            time.sleep(0.1)


def assert_ledger_is_the_fakes(budget: dict[str, Any], fake: FakeAnthropic) -> None:
    u = fake.usage
    assert budget["calls"] == fake.calls
    assert budget["tokens"] == {
        "input": u["input_tokens"],
        "output": u["output_tokens"],
        "cache_write": u["cache_creation_input_tokens"],
        "cache_read": u["cache_read_input_tokens"],
    }
    assert budget["spent_usd"] == pytest.approx(fake_cost(fake), abs=1e-6)
    assert budget["uncertain_usd"] == 0


@pytest.fixture(scope="module")
def cluster(tmp_path_factory) -> Iterator[tuple[list[str], FakeAnthropic]]:
    tmp = tmp_path_factory.mktemp("replicas")
    redis = RedisServer(tmp / "redis").start()
    with FakeAnthropic(answer=DECIDE, latency=0.5) as fake:
        env = claude_env(fake, ORACLE_STORE=redis.url, ORACLE_ADMIN_KEY="adm")
        servers = start_replicas(tmp, 3, env)
        try:
            yield [s.url for s in servers], fake
        finally:
            for s in servers:
                s.stop()
            redis.stop()


def fresh(urls: list[str], fake: FakeAnthropic, **limits: Any) -> None:
    """A reset budget with ``limits`` (through one replica) and a fake with zero counters."""
    r = httpx.put(urls[0] + "/budget", json={"reset": True, **limits}, headers=ADMIN)
    assert r.status_code == 200, r.text
    fake.reset()


def test_64_distinct_asks_over_three_replicas_keep_a_budget_of_10_calls(cluster):
    urls, fake = cluster
    fresh(urls, fake, limit_calls=10)
    responses = burst(urls, observations(64, speed=21.0))
    assert all(isinstance(r, httpx.Response) and r.status_code == 200 for r in responses)
    sources = [r.json()["source"] for r in responses]  # type: ignore[union-attr]
    assert fake.calls == 10  # the budget exactly: no replica overspent, none held back
    assert sources.count("claude") == 10 and sources.count("heuristic") == 54
    for url in urls:  # one ledger, the same on every replica
        budget = settled_budget(url)
        assert_ledger_is_the_fakes(budget, fake)
        assert budget["remaining_calls"] == 0 and budget["refused"] >= 54


def test_32_identical_asks_over_three_replicas_make_one_call(cluster):
    urls, fake = cluster
    fresh(urls, fake, limit_calls=100)
    body = observations(1, speed=23.0)[0]
    responses = burst(urls, [body] * 32)
    assert all(isinstance(r, httpx.Response) and r.status_code == 200 for r in responses)
    assert fake.calls == 1
    answers = {(r.json()["action"], r.json()["source"] in ("claude", "cache")) for r in responses}  # type: ignore[union-attr]
    assert answers == {(4, True)}  # SLOWER, the LLM's, for all 32
    assert_ledger_is_the_fakes(settled_budget(urls[2]), fake)
    # And the answer is in the shared cache for every replica, at no further cost.
    for url in urls:
        assert httpx.post(url + "/recommend", json=body).json()["source"] == "cache"
    assert fake.calls == 1


@pytest.mark.serial
def test_a_backend_put_on_one_replica_is_served_by_all_three_within_a_second(cluster):
    urls, fake = cluster
    fresh(urls, fake, limit_calls=100)
    body = {"chain": ["heuristic"], "surrogate_min_confidence": 0.8}
    r = httpx.put(urls[1] + "/backend", json=body, headers=ADMIN)
    assert r.status_code == 200, r.text
    put_at = time.monotonic()
    for url in urls:  # GET /backend on any replica shows the stored chain at once
        state = httpx.get(url + "/backend").json()
        assert state["chain"] == ["heuristic"] and state["surrogate_min_confidence"] == 0.8
    pending = {url: obs for url, obs in zip(urls, observations(3, speed=27.0), strict=True)}
    with httpx.Client() as http:  # one client for the polls (httpx.post builds one a call)
        while pending and time.monotonic() - put_at < 1.0:  # the bound: one second
            for url, obs in list(pending.items()):
                if http.post(url + "/recommend", json=obs).json()["source"] == "heuristic":
                    del pending[url]
    assert not pending, f"still on the old chain after 1 s: {sorted(pending)}"
    assert fake.calls == 0
    restore = {"chain": ["cache", "claude", "heuristic"], "surrogate_min_confidence": 0.9}
    assert httpx.put(urls[2] + "/backend", json=restore, headers=ADMIN).status_code == 200
    assert httpx.get(urls[0] + "/backend").json()["chain"] == restore["chain"]


def test_redis_sigkilled_mid_burst_no_500_no_spend_unrecorded(tmp_path):
    redis = RedisServer(tmp_path / "redis").start()  # this test's own: it kills it
    with FakeAnthropic(answer=DECIDE, latency=0.3) as fake:
        env = claude_env(fake, ORACLE_STORE=redis.url, ORACLE_LLM_CONCURRENCY="4")
        servers = start_replicas(tmp_path, 3, env)
        urls = [s.url for s in servers]
        try:
            items = observations(60, speed=19.0)
            results: list[httpx.Response | Exception] = []
            asking = threading.Thread(target=lambda: results.extend(burst(urls, items)))
            asking.start()
            deadline = time.monotonic() + 30
            while fake.ok_calls < 4:  # mid-burst: calls answered, more in flight and waiting
                assert time.monotonic() < deadline
                time.sleep(0.01)
            redis.kill()
            time.sleep(1.0)  # requests keep coming while Redis is away
            down = burst(urls, observations(9, speed=17.0))
            redis.start()
            back_at = time.monotonic()
            asking.join()
            every = results + down
            codes = [r.status_code if isinstance(r, httpx.Response) else repr(r) for r in every]
            assert codes == [200] * len(every)  # never a 500, nor a dropped connection
            # While Redis was away the LLM was not asked (fail closed): the heuristic answered.
            assert {r.json()["source"] for r in down} <= {"heuristic"}  # type: ignore[union-attr]
            # Back within seconds of Redis: a new prompt is the LLM's again.
            fresh_obs = observations(1, speed=15.0)[0]
            with httpx.Client(base_url=urls[0], timeout=30) as http:  # one for the polls
                while True:
                    r = http.post("/recommend", json=fresh_obs)
                    if r.json()["source"] == "claude":
                        break
                    assert time.monotonic() - back_at < 10, r.json()
                    time.sleep(0.2)
            # Every call the fake answered is in the ledger, settlements made while Redis was
            # down included; every call the ledger counts reached the fake.
            assert_ledger_is_the_fakes(settled_budget(urls[1]), fake)
        finally:
            for s in servers:
                s.stop()
            redis.stop()
