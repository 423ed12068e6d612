"""The LLM links through the official SDKs against the wire-level fakes of :mod:`fakes`.

The app runs in-process (ASGI, its real lifespan) on the test's event loop, so that many
requests are really concurrent; the fakes run on loopback in their own threads.
"""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import pytest

from fakes import FakeAnthropic, FakeOpenAI
from oracle_service.distill import DistillationLog
from tests.conftest import distinct_observations, highway_obs
from tests.helpers.llm import ADMIN, DECIDE, MODEL, claude_env, claude_settings, fake_cost, llm_app

pytestmark = pytest.mark.anyio


async def test_claude_answers_with_rationale_and_cached_system(tmp_path):
    with FakeAnthropic(answer=DECIDE) as fake:
        async with llm_app(tmp_path, **claude_settings(fake)) as (http, _app):
            body = highway_obs(last_action="IDLE")
            first = (await http.post("/recommend", json=body)).json()
            assert (first["source"], first["label"], first["fallback"]) == (
                "claude",
                "SLOWER",
                False,
            )
            assert first["rationale"] == "The lead vehicle is slower and close."
            second = (await http.post("/recommend", json=body)).json()
            assert second["source"] == "cache" and second["label"] == "SLOWER"
            # A second, different scene reuses the cached system block.
            await http.post("/recommend", json=distinct_observations(1)[0])
            budget = (await http.get("/budget")).json()
    assert fake.calls == 2
    request = fake.requests[0]
    assert request["model"] == MODEL and "temperature" not in request  # refused by the API
    assert request["system"][0]["cache_control"] == {"type": "ephemeral"}
    assert "mature driving assistant" in request["system"][0]["text"]
    assert request["messages"][0]["content"].rstrip().endswith("Final decision: <final decision>")
    assert fake.usage["cache_read_input_tokens"] > 0  # the second call read the cached prefix
    assert budget["calls"] == 2
    assert budget["tokens"]["cache_read"] == fake.usage["cache_read_input_tokens"]
    assert budget["tokens"]["cache_write"] == fake.usage["cache_creation_input_tokens"]
    assert budget["spent_usd"] == pytest.approx(fake_cost(fake), abs=1e-12)
    records = list(DistillationLog(tmp_path / "cache"))
    assert len(records) == 2 and records[0].label == "SLOWER"
    assert records[0].model == f"claude:{MODEL}" and records[0].observation.env == "highway"


async def test_the_sdk_client_is_made_at_start_not_on_the_loop_at_the_first_call(tmp_path):
    # The import of the SDK would otherwise hold the event loop at the first call.
    with FakeAnthropic(answer=DECIDE) as fake:
        async with llm_app(tmp_path, **claude_settings(fake)) as (http, app):
            claude = app.state.chain.links["claude"]
            assert claude._client is not None and fake.calls == 0
            rec = (await http.post("/recommend", json=highway_obs())).json()
            assert rec["source"] == "claude" and claude.client() is claude._client
    async with llm_app(tmp_path / "nokey", chain="cache,claude,heuristic") as (http, app):
        assert app.state.chain.links["claude"]._client is None  # unconfigured: not imported


async def test_default_chain_with_a_key_answers_from_claude_without_fallback(tmp_path):
    with FakeAnthropic(answer=DECIDE) as fake:
        settings = claude_settings(fake)
        settings.pop("chain")  # the default with a key: cache,surrogate,claude,heuristic
        async with llm_app(tmp_path, **settings) as (http, _app):
            assert (await http.get("/backend")).json()["chain"] == [
                "cache", "surrogate", "claude", "heuristic"
            ]  # fmt: skip
            rec = (await http.post("/recommend", json=highway_obs())).json()
    assert (rec["source"], rec["fallback"]) == ("claude", False)
    assert fake.calls == 1


async def test_call_budget_holds_under_64_concurrent_requests(tmp_path):
    with FakeAnthropic(answer=DECIDE, latency=0.05) as fake:
        async with llm_app(tmp_path, **claude_settings(fake), budget_calls=10) as (http, _app):
            bodies = distinct_observations(64)
            answers = await asyncio.gather(*(http.post("/recommend", json=b) for b in bodies))
            budget = (await http.get("/budget")).json()
    assert all(a.status_code == 200 for a in answers)
    sources = [a.json()["source"] for a in answers]
    assert fake.calls <= 10
    assert sources.count("claude") == fake.ok_calls
    assert all(a.json()["fallback"] for a in answers if a.json()["source"] == "heuristic")
    assert budget["calls"] == fake.calls and budget["refused"] >= 54
    assert budget["spent_usd"] == pytest.approx(fake_cost(fake), abs=1e-12)
    assert budget["reserved_usd"] == 0


async def test_usd_budget_is_never_overspent(tmp_path):
    with FakeAnthropic(answer=DECIDE, latency=0.02) as fake:
        async with llm_app(tmp_path, **claude_settings(fake), budget_usd=0.05) as (http, _app):
            bodies = distinct_observations(40)
            await asyncio.gather(*(http.post("/recommend", json=b) for b in bodies))
            budget = (await http.get("/budget")).json()
    assert 0 < fake.ok_calls < 40
    assert fake_cost(fake) <= 0.05
    assert budget["spent_usd"] == pytest.approx(fake_cost(fake), abs=1e-12)


async def test_identical_prompts_in_flight_share_one_call(tmp_path):
    with FakeAnthropic(answer=DECIDE, latency=0.3) as fake:
        async with llm_app(tmp_path, **claude_settings(fake)) as (http, _app):
            body = highway_obs(last_action="FASTER")
            answers = await asyncio.gather(*(http.post("/recommend", json=body) for _ in range(32)))
    assert fake.calls == 1
    assert {a.json()["source"] for a in answers} <= {"claude", "cache"}
    assert {a.json()["label"] for a in answers} == {"SLOWER"}


async def test_a_batch_asks_the_llm_concurrently_and_keeps_order(tmp_path):
    with FakeAnthropic(answer=DECIDE, latency=0.2) as fake:
        async with llm_app(tmp_path, **claude_settings(fake), llm_concurrency=4) as (http, _app):
            bodies = distinct_observations(8)
            batch = (await http.post("/recommend/batch", json={"items": bodies})).json()["items"]
            singles = [(await http.post("/recommend", json=b)).json() for b in bodies]
    assert fake.calls == 8 and fake.max_in_flight > 1  # not one after another
    assert fake.max_in_flight <= 4
    assert [r["prompt_id"] for r in batch] == [r["prompt_id"] for r in singles]
    assert {r["source"] for r in singles} == {"cache"}


async def test_concurrency_limit(tmp_path):
    with FakeAnthropic(answer=DECIDE, latency=0.15) as fake:
        async with llm_app(tmp_path, **claude_settings(fake), llm_concurrency=3) as (http, _app):
            await asyncio.gather(
                *(http.post("/recommend", json=b) for b in distinct_observations(12))
            )
    assert fake.ok_calls == 12
    assert fake.max_in_flight <= 3


async def test_retries_honour_retry_after(tmp_path):
    with FakeAnthropic(answer=DECIDE, faults=["429", "529", "ok"], retry_after=0.3) as fake:
        async with llm_app(tmp_path, **claude_settings(fake)) as (http, _app):
            start = time.perf_counter()
            rec = (await http.post("/recommend", json=highway_obs())).json()
            elapsed = time.perf_counter() - start
            budget = (await http.get("/budget")).json()
    assert rec["source"] == "claude" and rec["fallback"] is False
    assert fake.calls == 3 and fake.ok_calls == 1
    assert elapsed >= 0.6  # waited retry-after twice
    assert budget["calls"] == 3  # every request that reached the provider is counted
    assert budget["spent_usd"] == pytest.approx(fake_cost(fake), abs=1e-12)


@pytest.mark.parametrize("fault", ["500", "529", "disconnect"])
async def test_persistent_faults_fall_back_never_500(tmp_path, fault):
    with FakeAnthropic(answer=DECIDE, faults=[fault] * 10, retry_after=0.0) as fake:
        async with llm_app(tmp_path, **claude_settings(fake), llm_retries=1) as (http, _app):
            response = await http.post("/recommend", json=highway_obs())
    assert response.status_code == 200
    rec = response.json()
    assert rec["source"] == "heuristic" and rec["fallback"] is True
    assert fake.calls == 2


async def test_timeouts_count_as_uncertain_spend(tmp_path):
    with FakeAnthropic(answer=DECIDE, faults=["timeout"] * 2, hang=2.0) as fake:
        settings = claude_settings(fake, llm_timeout=0.3, llm_retries=1)
        async with llm_app(tmp_path, **settings) as (http, _app):
            rec = (await http.post("/recommend", json=highway_obs())).json()
            budget = (await http.get("/budget")).json()
    assert rec["source"] == "heuristic" and rec["fallback"] is True
    assert budget["spent_usd"] == 0 and budget["uncertain_usd"] > 0 and budget["calls"] == 2


async def test_unparsable_answer_is_asked_once_more(tmp_path):
    with FakeAnthropic(answer=DECIDE, faults=["garbage", "ok"]) as fake:
        async with llm_app(tmp_path, **claude_settings(fake)) as (http, _app):
            rec = (await http.post("/recommend", json=highway_obs())).json()
    assert rec["source"] == "claude" and rec["label"] == "SLOWER"
    assert fake.calls == 2
    retry = fake.requests[1]["messages"]
    assert [m["role"] for m in retry] == ["user", "assistant", "user"]
    assert "Final decision" in retry[-1]["content"]

    with FakeAnthropic(answer=DECIDE, faults=["garbage", "garbage"]) as fake:
        async with llm_app(tmp_path, **claude_settings(fake)) as (http, _app):
            rec = (await http.post("/recommend", json=distinct_observations(2)[1])).json()
    assert rec["source"] == "heuristic" and rec["fallback"] is True and fake.calls == 2


async def test_wrong_key_is_not_retried(tmp_path):
    with FakeAnthropic(answer=DECIDE, api_key="the-right-key") as fake:
        async with llm_app(tmp_path, **claude_settings(fake)) as (http, _app):
            rec = (await http.post("/recommend", json=highway_obs())).json()
    assert rec["source"] == "heuristic" and rec["fallback"] is True
    assert fake.calls == 1


async def test_openai_link_and_runtime_swap(tmp_path):
    with (
        FakeAnthropic(answer=DECIDE) as claude,
        FakeOpenAI(answer="Keep going.\nFinal decision: IDLE") as groq,
    ):
        settings = claude_settings(
            claude, openai_base_url=groq.base_url, openai_api_key="gsk", openai_model="llama-3"
        )
        async with llm_app(tmp_path, **settings) as (http, _app):
            body = highway_obs()
            assert (await http.post("/recommend", json=body)).json()["source"] == "claude"
            swap = {"chain": ["cache", "openai", "heuristic"]}
            assert (await http.put("/backend", json=swap, headers=ADMIN)).status_code == 200
            rec = (await http.post("/recommend", json=body)).json()
            # The cache holds Claude's answer, keyed by Claude's model: the new teacher is asked.
            assert (rec["source"], rec["label"]) == ("openai", "IDLE")
            assert (await http.post("/recommend", json=body)).json()["source"] == "cache"
            budget = (await http.get("/budget")).json()
    assert claude.calls == 1 and groq.calls == 1
    assert groq.requests[0]["messages"][0]["role"] == "system"
    assert budget["calls"] == 2


async def test_budget_endpoints(tmp_path):
    with FakeAnthropic(answer=DECIDE) as fake:
        async with llm_app(tmp_path, **claude_settings(fake), budget_calls=1) as (http, _app):
            await http.post("/recommend", json=distinct_observations(1)[0])
            state = (await http.get("/budget")).json()
            assert (state["limit_calls"], state["calls"], state["remaining_calls"]) == (1, 1, 0)
            rec = (await http.post("/recommend", json=distinct_observations(2)[1])).json()
            assert rec["source"] == "heuristic" and rec["fallback"] is True
            assert (await http.put("/budget", json={"limit_calls": 5})).status_code == 401
            raised = await http.put("/budget", json={"limit_calls": 5}, headers=ADMIN)
            assert raised.json()["limit_calls"] == 5 and raised.json()["spent_usd"] > 0
            rec = (await http.post("/recommend", json=distinct_observations(3)[2])).json()
            assert rec["source"] == "claude"
            reset = await http.put("/budget", json={"reset": True}, headers=ADMIN)
            assert reset.json()["calls"] == 0 and reset.json()["spent_usd"] == 0
            bad = await http.put("/budget", json={"limit_usd": -1}, headers=ADMIN)
            assert bad.status_code == 422
    assert fake.calls == 2


async def test_two_processes_share_one_budget(tmp_path, oracle_server):
    with FakeAnthropic(answer=DECIDE, latency=0.05) as fake:
        env = claude_env(fake, ORACLE_BUDGET_CALLS="6")
        a, b = oracle_server(**env), oracle_server(**env)
        bodies = distinct_observations(20)
        async with httpx.AsyncClient(timeout=30) as http:
            answers = await asyncio.gather(
                *(
                    http.post((a if i % 2 else b).url + "/recommend", json=x)
                    for i, x in enumerate(bodies)
                )
            )
            budget = (await http.get(a.url + "/budget")).json()
    assert all(r.status_code == 200 for r in answers)
    assert fake.calls == 6 and budget["calls"] == 6
    assert budget["spent_usd"] == pytest.approx(fake_cost(fake), abs=1e-12)
    assert json.dumps(budget)  # served as JSON by the other process too
