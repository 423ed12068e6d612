"""The asynchronous teacher (issue 15): the response never waits on the LLM, the queue is bounded,
deduplicated and paced, the budget stays exact while it drains, and a SIGKILL mid-queue loses
nothing of the ledger or the distillation log.

The app runs in-process (its real lifespan, on the test's event loop) against the wire-level fake
Claude on loopback; the SIGKILL test runs ``python -m oracle_service`` as a real process.
"""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import pytest

from fakes import FakeAnthropic
from oracle_service.distill import DistillationLog
from tests.conftest import distinct_observations, highway_obs
from tests.helpers import waits
from tests.helpers.llm import ADMIN, DECIDE, claude_env, claude_settings, fake_cost, llm_app

pytestmark = pytest.mark.anyio


def async_settings(fake, **more):
    return claude_settings(fake, chain_mode="async", **more)


async def wait_for(predicate, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not await predicate():
        assert time.monotonic() < deadline, "condition not reached in time"
        await asyncio.sleep(0.02)


async def queue_of(http) -> dict:
    return (await http.get("/budget")).json()["queue"]


@pytest.mark.serial
async def test_the_answer_never_waits_for_a_slow_llm(tmp_path):
    with FakeAnthropic(answer=DECIDE, latency=5.0) as fake:
        async with llm_app(tmp_path, **async_settings(fake)) as (http, _app):
            body = highway_obs(last_action="IDLE")
            started = time.perf_counter()
            rec = (await http.post("/recommend", json=body)).json()
            waited = time.perf_counter() - started
            # Answered by the stand-in while the fake is still on its 5 s call.
            assert (rec["source"], rec["deferred"], rec["fallback"]) == ("heuristic", True, False)
            assert rec["latency_ms"] < 100.0 and waited < 5.0
            await wait_for(lambda: _in_flight(fake))
            assert fake.ok_calls == 0
            queue = await queue_of(http)
            assert queue["mode"] == "async" and queue["queued"] == 1 and queue["in_flight"] == 1
            # A batch is answered at once too.
            batch = await http.post("/recommend/batch", json={"items": distinct_observations(5)})
            assert all(item["deferred"] for item in batch.json()["items"])


async def _in_flight(fake) -> bool:
    return fake.in_flight > 0


async def test_the_llm_answer_lands_in_the_cache_and_the_log(tmp_path):
    with FakeAnthropic(answer=DECIDE, latency=0.05) as fake:
        async with llm_app(tmp_path, **async_settings(fake)) as (http, app):
            body = highway_obs(last_action="IDLE")
            first = (await http.post("/recommend", json=body)).json()
            assert first["deferred"] and first["source"] == "heuristic"
            assert await app.state.chain.queue.drained(timeout=20)
            second = (await http.post("/recommend", json=body)).json()
            queue = await queue_of(http)
            metrics = (await http.get("/metrics")).text
    # The teacher's own answer, from the cache: no second call, nothing deferred.
    assert (second["source"], second["label"], second["deferred"]) == ("cache", "SLOWER", False)
    assert second["prompt_id"] == first["prompt_id"]
    assert fake.calls == 1 and queue["asked"] == 1 and queue["answered"] == 1
    assert queue["answers"] == {"heuristic": 1, "cache": 1}
    assert queue["deferred"] == {"heuristic": 1}
    records = list(DistillationLog(tmp_path / "cache"))
    assert len(records) == 1 and records[0].label == "SLOWER"
    assert 'oracle_deferred_answers_total{source="heuristic"} 1.0' in metrics
    assert 'oracle_teacher_queue_asks_total{result="answered"} 1.0' in metrics
    assert "oracle_teacher_queue_depth 0.0" in metrics


async def test_identical_prompts_are_asked_once(tmp_path):
    with FakeAnthropic(answer=DECIDE, latency=0.3) as fake:
        async with llm_app(tmp_path, **async_settings(fake)) as (http, app):
            body = highway_obs(last_action="IDLE")
            answers = await asyncio.gather(*(http.post("/recommend", json=body) for _ in range(32)))
            assert all(a.json()["deferred"] for a in answers)
            assert await app.state.chain.queue.drained(timeout=20)
            queue = await queue_of(http)
    assert fake.calls == 1
    assert queue["queued"] == 1 and queue["duplicates"] == 31


async def test_the_queue_is_bounded_and_paced(tmp_path):
    with FakeAnthropic(answer=DECIDE) as fake:
        settings = async_settings(
            fake, async_queue_size=3, async_calls_per_window=2, async_window_s=60.0
        )
        async with llm_app(tmp_path, **settings) as (http, _app):
            bodies = distinct_observations(10)
            for body in bodies[:2]:
                assert (await http.post("/recommend", json=body)).json()["deferred"]

            async def two_answered() -> bool:
                return (await queue_of(http))["answered"] == 2

            await wait_for(two_answered)  # the window's two calls are spent
            for body in bodies[2:]:
                assert (await http.post("/recommend", json=body)).json()["deferred"]
            await asyncio.sleep(0.3)  # nothing more starts in this window
            queue = await queue_of(http)
            metrics = (await http.get("/metrics")).text
    # Three of the later offers wait; the other five found the queue full of items as
    # uncertain as they are (no surrogate: all alike), so they were dropped.
    assert fake.calls == 2 and queue["asked"] == 2 and queue["calls_in_window"] == 2
    assert queue["depth"] == 3 and queue["capacity"] == 3
    assert queue["queued"] == 5 and queue["dropped"] == 5 and queue["evicted"] == 0
    assert 'oracle_teacher_queue_offers_total{event="dropped"} 5.0' in metrics
    assert "oracle_teacher_queue_calls_in_window 2.0" in metrics


async def test_the_budget_stays_exact_while_the_queue_drains_under_concurrency(tmp_path):
    with FakeAnthropic(answer=DECIDE, latency=0.05) as fake:
        settings = async_settings(fake, budget_calls=10, llm_concurrency=4)
        async with llm_app(tmp_path, **settings) as (http, _app):
            bodies = distinct_observations(64)
            answers = await asyncio.gather(*(http.post("/recommend", json=b) for b in bodies))

            async def held() -> bool:
                queue = await queue_of(http)
                return queue["held_for_budget"] and queue["in_flight"] == 0

            await wait_for(held)
            budget = (await http.get("/budget")).json()
            # Raising the budget lets the queue go on with what it kept.
            await http.put("/budget", json={"limit_calls": 20}, headers=ADMIN)

            async def twenty() -> bool:
                return (await http.get("/budget")).json()["calls"] == 20

            await wait_for(twenty)
            await wait_for(held)
            raised = (await http.get("/budget")).json()
    assert all(a.status_code == 200 and a.json()["deferred"] for a in answers)
    assert budget["calls"] == 10 and raised["calls"] == 20 == fake.calls
    assert raised["reserved_calls"] == 0 and raised["reserved_usd"] == 0
    assert raised["spent_usd"] == pytest.approx(fake_cost(fake), abs=1e-12)
    queue = budget["queue"]
    # Once the budget was spent the queue kept its items instead of throwing them away: it
    # started no more asks than the calls left, so the ledger refused none.
    assert queue["answered"] == 10 and queue["depth"] == 54 and queue["failed"] == {}
    assert raised["queue"]["answered"] == 20
    assert len(list(DistillationLog(tmp_path / "cache"))) == 20


async def test_the_mode_is_swapped_with_the_chain_and_labels_still_ask_the_teacher(tmp_path):
    with FakeAnthropic(answer=DECIDE) as fake:
        async with llm_app(tmp_path, **claude_settings(fake)) as (http, _app):
            assert (await http.get("/backend")).json()["mode"] == "sync"
            put = {"chain": ["cache", "claude", "heuristic"], "mode": "async"}
            assert (await http.put("/backend", json=put, headers=ADMIN)).json()["mode"] == "async"
            # A PUT that names no mode keeps it.
            keep = {"chain": ["cache", "claude", "heuristic"], "surrogate_min_confidence": 0.8}
            assert (await http.put("/backend", json=keep, headers=ADMIN)).json()["mode"] == "async"
            bad = await http.put("/backend", json={**put, "mode": "later"}, headers=ADMIN)
            assert bad.status_code == 422 and "mode" in bad.text
            job = (await http.post("/label", json={"items": distinct_observations(3)})).json()

            async def done() -> bool:
                return (await http.get(f"/label/{job['job_id']}")).json()["state"] == "done"

            await wait_for(done)
            rows = [
                json.loads(line)
                for line in (await http.get(f"/label/{job['job_id']}/results")).text.splitlines()
            ]
            schema = (await http.get("/openapi.json")).json()["components"]["schemas"]
    # A label is the teacher's own word, never a stand-in.
    assert sorted(r["source"] for r in rows) == ["claude"] * 3
    assert "deferred" in schema["Recommendation"]["properties"]
    assert "queue" in schema["BudgetView"]["properties"]


@pytest.mark.integration
def test_sigkill_mid_queue_loses_nothing_of_the_ledger_or_the_log(oracle_server, tmp_path):
    items = distinct_observations(40)
    with FakeAnthropic(answer=DECIDE, latency=0.2) as fake:
        env = claude_env(fake, ORACLE_CHAIN_MODE="async", ORACLE_LLM_CONCURRENCY="2")
        first = oracle_server(**env)
        for body in items:  # every answer comes at once; the queue fills
            assert httpx.post(first.url + "/recommend", json=body, timeout=30).json()["deferred"]
        deadline = time.monotonic() + 30
        while fake.ok_calls < 6:  # mid-queue: some asked, most still waiting
            assert time.monotonic() < deadline
            time.sleep(0.01)
        first.stop(sig="kill")
        # The calls the dead process left on the fake finish there (answered or abandoned).
        waits.wait_for(lambda: fake.in_flight == 0, what="the fake's calls ended", timeout=30)
        assert fake.calls < len(items)

        records = list(DistillationLog(tmp_path / "cache"))
        lines = (tmp_path / "cache" / DistillationLog.RELATIVE_PATH).read_text().splitlines()
        assert len(lines) == len(records) and all(json.loads(line) for line in lines)
        second = oracle_server(**env)  # same cache directory
        budget = httpx.get(second.url + "/budget").json()
        # Every answered call is in the ledger and in the log; none is still reserved; calls
        # the kill cut off count as maybe billed, never as free.
        assert budget["reserved_calls"] == 0 and budget["reserved_usd"] == 0
        assert len(records) <= budget["calls"] <= fake.calls + 2  # 2 = ORACLE_LLM_CONCURRENCY
        billed = fake_cost(fake)
        assert budget["spent_usd"] <= billed + 1e-12
        assert billed <= budget["spent_usd"] + budget["uncertain_usd"] + 1e-12
        # What the LLM answered before the kill is served from the cache, never asked again.
        logged = {r.prompt_id for r in records}
        calls = fake.calls
        hits = 0
        for body in items:
            rec = httpx.post(second.url + "/recommend", json=body, timeout=30).json()
            hits += rec["source"] == "cache"
            assert (rec["source"] == "cache") == (rec["prompt_id"] in logged)
        assert hits == len(logged) > 0
        # The rest is queued again by the restarted process (the queue is what a crash loses).
        second_queue = httpx.get(second.url + "/budget").json()["queue"]
        assert second_queue["queued"] == len(items) - hits
        assert fake.calls >= calls


def test_a_queue_with_no_room_is_refused():
    from oracle_service.metrics import Metrics
    from oracle_service.teacher import LocalTeacherQueue

    for kwargs, message in [
        ({"capacity": 0}, "room for at least 1"),
        ({"calls_per_window": 0}, "calls_per_window"),
        ({"window_s": 0.0}, "window_s"),
    ]:
        with pytest.raises(ValueError, match=message):
            LocalTeacherQueue({}, Metrics(), None, **kwargs)
