"""``/label`` jobs: in-process against the fake Claude, and a real server killed mid-job."""

from __future__ import annotations

import asyncio
import sqlite3
import time
from collections import Counter

import httpx
import pytest

from fakes import FakeAnthropic
from tests.conftest import distinct_observations
from tests.helpers.jobs import results, results_async, wait_done, wait_done_async
from tests.helpers.llm import DECIDE, claude_env, claude_settings, fake_cost, llm_app
from tests.helpers.waits import wait_for

pytestmark = pytest.mark.anyio


def batch_cost(fake: FakeAnthropic) -> float:
    return fake_cost(fake, discount=0.5)  # the Message Batches API is half price


def items_with_repeats() -> list[dict]:
    distinct = distinct_observations(15)
    return distinct + distinct[:5]  # 20 items, 15 distinct prompts


async def test_online_job_labels_every_item_once_per_prompt(tmp_path):
    with FakeAnthropic(answer=DECIDE, latency=0.05) as fake:
        async with llm_app(tmp_path, **claude_settings(fake), label_concurrency=4) as (http, _app):
            items = items_with_repeats()
            start = time.perf_counter()
            accepted = await http.post("/label", json={"items": items, "backend": "claude"})
            assert accepted.status_code == 202 and time.perf_counter() - start < 1.0
            job = accepted.json()
            assert job["total"] == 20
            status = await wait_done_async(http, job["job_id"])
            labeled = await results_async(http, job["job_id"])
    assert (status["state"], status["done"], status["failed"]) == ("done", 20, 0)
    assert [r["index"] for r in labeled] == list(range(20))
    assert {r["label"] for r in labeled} == {"SLOWER"}
    assert {r["source"] for r in labeled} <= {"claude", "cache"}
    assert fake.ok_calls == 15 == fake.calls


@pytest.mark.slow  # the label worker's process
async def test_job_with_the_heuristic_and_bad_requests(tmp_path):
    async with llm_app(tmp_path, chain="cache,heuristic") as (http, _app):
        items = distinct_observations(6)
        job = (await http.post("/label", json={"items": items, "backend": "heuristic"})).json()
        status = await wait_done_async(http, job["job_id"])
        assert status["done"] == 6 and status["backend"] == "heuristic"
        assert {r["source"] for r in await results_async(http, job["job_id"])} == {"heuristic"}

        assert (await http.get("/label/nope")).status_code == 404
        assert (await http.get("/label/nope/results")).status_code == 404
        assert (await http.post("/label", json={"items": []})).status_code == 422
        bad_item = {"items": [{"env": "highway", "kinematics": [[1, 0]]}]}
        assert (await http.post("/label", json=bad_item)).status_code == 422
        batch_openai = {"items": items, "backend": "openai", "mode": "batch"}
        response = await http.post("/label", json=batch_openai)
        assert response.status_code == 422 and "batch" in response.json()["detail"]


async def test_a_backend_not_configured_is_refused_before_any_job(tmp_path):
    """It was accepted (202), and every item failed (issue 27)."""
    async with llm_app(tmp_path, chain="cache,heuristic") as (http, _app):  # no Claude key
        for mode in ("online", "batch"):
            body = {"items": distinct_observations(3), "backend": "claude", "mode": mode}
            refused = await http.post("/label", json=body)
            assert refused.status_code == 422, refused.text
            detail = refused.json()["detail"]
            assert "'claude' cannot label here" in detail and "ANTHROPIC_API_KEY" in detail
        body = {"items": distinct_observations(3), "backend": "surrogate"}  # no model loaded
        refused = await http.post("/label", json=body)
        assert refused.status_code == 422 and "no surrogate model" in refused.json()["detail"]
    with sqlite3.connect(tmp_path / "cache" / "jobs.sqlite3") as db:
        assert db.execute("SELECT COUNT(*) FROM jobs").fetchone() == (0,)


async def test_batch_mode_uses_the_message_batches_api(tmp_path):
    with FakeAnthropic(answer=DECIDE) as fake:
        settings = claude_settings(fake, batch_poll_seconds=0.05)
        async with llm_app(tmp_path, **settings) as (http, _app):
            items = items_with_repeats()
            body = {"items": items, "backend": "claude", "mode": "batch"}
            job = (await http.post("/label", json=body)).json()
            status = await wait_done_async(http, job["job_id"])
            labeled = await results_async(http, job["job_id"])
            budget = (await http.get("/budget")).json()
            # The answers went to the cache: asking again costs nothing.
            again = (await http.post("/recommend", json=items[0])).json()
    assert (status["state"], status["done"], status["mode"]) == ("done", 20, "batch")
    assert [r["index"] for r in labeled] == list(range(20))
    assert fake.batch_requests == 15 and fake.calls == 0
    assert again["source"] == "cache"
    assert budget["spent_usd"] == pytest.approx(batch_cost(fake), abs=1e-12)
    assert budget["reserved_usd"] == 0


def test_sigkill_mid_job_resumes_without_asking_twice(tmp_path, oracle_server):
    with FakeAnthropic(answer=DECIDE, latency=0.15) as fake:
        env = claude_env(fake, ORACLE_LABEL_CONCURRENCY="2")
        items = distinct_observations(30)
        first = oracle_server(**env)
        with httpx.Client(base_url=first.url, timeout=30) as http:  # one client for the polls
            job = http.post("/label", json={"items": items, "backend": "claude"}).json()
            deadline = time.monotonic() + 30
            while http.get(f"/label/{job['job_id']}").json()["done"] < 8:
                assert time.monotonic() < deadline
                time.sleep(0.02)
        first.stop(sig="kill")
        done_at_kill = fake.ok_calls

        second = oracle_server(**env)  # same cache directory: the job resumes by itself
        with httpx.Client(base_url=second.url, timeout=30) as http:
            status = wait_done(http, job["job_id"], timeout=60)
            labeled = results(http, job["job_id"])
        # The calls that the killed process left behind finish on the fake.
        wait_for(lambda: fake.in_flight == 0, what="the fake's calls ended", timeout=30)
    assert (status["state"], status["done"], status["failed"]) == ("done", 30, 0)
    assert [r["index"] for r in labeled] == list(range(30))  # nothing lost, nothing twice
    assert done_at_kill >= 8
    # What the first process recorded is not asked again. The only prompts the fake may have
    # answered twice are those in flight at the kill (at most ORACLE_LABEL_CONCURRENCY = 2):
    # the fake may have sent the answer just before the process died, unrecorded, so the
    # restarted job asks for it once more.
    asked = Counter(r["messages"][0]["content"] for r in fake.requests if r.get("messages"))
    twice = [n for n in asked.values() if n > 1]
    assert len(asked) == 30 and len(twice) <= 2 and all(n == 2 for n in twice)
    assert 30 <= fake.ok_calls <= 30 + len(twice)


async def test_batch_job_resumes_the_same_batch_after_a_restart(tmp_path):
    with FakeAnthropic(answer=DECIDE, batch_pending_polls=10**6) as fake:
        settings = claude_settings(fake, batch_poll_seconds=0.02)
        items = distinct_observations(6)
        async with llm_app(tmp_path, **settings) as (http, app):
            body = {"items": items, "backend": "claude", "mode": "batch"}
            job = (await http.post("/label", json=body)).json()
            store = app.state.jobs.store
            for _ in range(200):
                if (await store.job(job["job_id"]))["batch_id"]:
                    break
                await asyncio.sleep(0.02)
            assert (await store.job(job["job_id"]))["batch_id"]
        # The service stopped with the batch in progress; it ends while the service is down.
        fake.batch_pending_polls = 0
        async with llm_app(tmp_path, **settings) as (http, _app):
            status = await wait_done_async(http, job["job_id"])
            budget = (await http.get("/budget")).json()
    assert (status["state"], status["done"]) == ("done", 6)
    assert fake.batches_created == 1 and fake.batch_requests == 6
    assert budget["reserved_usd"] == 0
    assert budget["spent_usd"] == pytest.approx(batch_cost(fake), abs=1e-12)
