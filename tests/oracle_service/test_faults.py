"""LLM faults at 30 % (issue 7): every request answered, the ledger exact, full recovery."""

from __future__ import annotations

import asyncio

import pytest

from fakes import FakeAnthropic
from tests.conftest import distinct_observations
from tests.helpers.llm import DECIDE, claude_settings, fake_cost, llm_app

pytestmark = pytest.mark.anyio


async def test_thirty_percent_faults_then_recovery(tmp_path):
    items = distinct_observations(160)
    with FakeAnthropic(answer=DECIDE, fault_rate=0.3, seed=11, retry_after=0.0) as fake:
        async with llm_app(tmp_path, **claude_settings(fake), llm_retries=1) as (http, _app):
            gate = asyncio.Semaphore(16)

            async def ask(observation):
                async with gate:
                    return await http.post("/recommend", json=observation)

            responses = await asyncio.gather(*(ask(o) for o in items[:120]))
            assert [r.status_code for r in responses] == [200] * 120  # every request answered
            answers = [r.json() for r in responses]
            faulted = [o for o in fake.outcomes if o != "ok"]
            budget = (await http.get("/budget")).json()

            # The faults were real: 429, 529, 500 and answers without a decision, ~30 %.
            assert 0.2 < len(faulted) / len(fake.outcomes) < 0.4
            assert {"429", "529", "500", "garbage"} <= set(faulted)
            sources = {a["source"] for a in answers}
            # One retry: a call fails twice about one time in ten, so both paths are taken.
            assert sources == {"claude", "heuristic"}
            # Answers a later link gave because the LLM failed say so.
            assert all(a["fallback"] for a in answers if a["source"] == "heuristic")
            assert not any(a["fallback"] for a in answers if a["source"] == "claude")
            # The ledger charged exactly what the fake counted (faults cost nothing, garbage
            # answers cost their tokens), and nothing is left uncertain.
            assert budget["spent_usd"] == pytest.approx(fake_cost(fake), rel=1e-9, abs=1e-12)
            assert budget["uncertain_usd"] == 0 and budget["reserved_usd"] == 0

            # The faults stop: full LLM service again, no fallback.
            fake.set_faults(rate=0.0)
            recovered = [(await http.post("/recommend", json=o)).json() for o in items[120:]]
            assert {(a["source"], a["fallback"]) for a in recovered} == {("claude", False)}
            budget = (await http.get("/budget")).json()
            assert budget["spent_usd"] == pytest.approx(fake_cost(fake), rel=1e-9, abs=1e-12)
