"""Label jobs whose links need only the CPU are answered in a worker process, with the answers
(and the cache entries) that the service's own chain gives."""

from __future__ import annotations

import json
import time
from pathlib import Path

import httpx
import pytest

from oracle_service.domain.chain import ChainConfig
from oracle_service.jobs.worker import runs_in_worker
from tests.conftest import distinct_observations
from tests.helpers.jobs import results_async, wait_done, wait_done_async
from tests.helpers.llm import llm_app

pytestmark = [pytest.mark.slow, pytest.mark.anyio]  # the label worker's process pool


@pytest.mark.parametrize(
    ("chain", "in_worker"),
    [
        (("cache", "heuristic"), True),
        (("heuristic",), True),
        (("cache",), False),  # nothing there always answers: items may fail, in the loop
        (("cache", "surrogate", "heuristic"), False),
        (("cache", "claude", "heuristic"), False),
    ],
)
def test_which_jobs_run_in_the_worker(chain, in_worker):
    assert runs_in_worker(ChainConfig(chain)) is in_worker


async def test_a_worker_job_answers_as_the_chain_does_and_fills_the_cache(tmp_path):
    items = distinct_observations(40)
    async with llm_app(tmp_path, chain="cache,heuristic") as (http, app):
        job = (await http.post("/label", json={"items": items})).json()
        status = await wait_done_async(http, job["job_id"])
        labeled = await results_async(http, job["job_id"])
        assert app.state.jobs.worker._pool is not None  # the worker process answered
        assert (status["state"], status["done"], status["failed"]) == ("done", 40, 0)
        assert {r["source"] for r in labeled} == {"heuristic"}
        asked = [(await http.post("/recommend", json=item)).json() for item in items]
        # The same actions as the service's own chain, which finds them in the cache the
        # worker wrote (a recommendation from the cache is what the job's heuristic said).
        assert [a["action"] for a in asked] == [r["action"] for r in labeled]
        assert {a["source"] for a in asked} == {"cache"}
        metrics = (await http.get("/metrics")).text
        assert 'oracle_answers_total{fallback="false",source="heuristic"} 40.0' in metrics
        again = (await http.post("/label", json={"items": items})).json()
        await wait_done_async(http, again["job_id"])
        assert {r["source"] for r in await results_async(http, again["job_id"])} == {"cache"}


def _children(pid: int) -> set[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return {int(p) for p in path.read_text().split()} if path.exists() else set()


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper has ended)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "\nState:\tZ" not in status


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux's /proc")
def test_a_killed_service_leaves_no_worker_behind(oracle_server):
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    before = _children(server.proc.pid)
    with httpx.Client(base_url=server.url) as http:
        job = http.post("/label", json={"items": distinct_observations(20)}).json()
        assert wait_done(http, job["job_id"], timeout=30)["state"] == "done"
    workers = {pid for pid in _children(server.proc.pid) - before if _alive(pid)}
    assert workers, "the job was not answered by a worker process"
    server.stop(sig="kill")
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in workers):
        assert time.monotonic() < deadline, f"worker(s) {workers} outlived the killed service"
        time.sleep(0.05)


async def test_a_big_label_body_is_read_by_the_same_rules_in_the_worker(tmp_path):
    """Over OFF_LOOP_BYTES a /label body is validated in the worker process: the same answers
    as a small body, refusals included."""
    from oracle_service.contract.body import OFF_LOOP_BYTES

    items = distinct_observations(1)
    small = json.dumps({"items": items}).encode()
    n = OFF_LOOP_BYTES // len(json.dumps(items[0])) + 10
    big_items = items * n
    big = json.dumps({"items": big_items}).encode()
    assert len(big) > OFF_LOOP_BYTES > len(small)
    bad = json.loads(big)
    bad["items"][n - 1]["kinematics"][0][1] = "1"  # a string for a number: strict
    async with llm_app(tmp_path, chain="cache,heuristic") as (http, app):
        post = lambda body: http.post("/label", content=body)  # noqa: E731
        accepted = await post(b"\xef\xbb\xbf" + big)  # a BOM, skipped
        assert accepted.status_code == 202 and accepted.json()["total"] == n
        assert app.state.jobs.worker._pool is not None
        status = await wait_done_async(http, accepted.json()["job_id"])
        assert (status["state"], status["done"]) == ("done", n)
        refused_small = await post(json.dumps({"items": bad["items"][n - 1 :]}).encode())
        refused_big = await post(json.dumps(bad).encode())
        assert refused_big.status_code == refused_small.status_code == 422
        [error] = refused_big.json()["detail"]
        assert error["loc"] == ["body", "items", n - 1, "kinematics", 0, 1]
        assert error["type"] == refused_small.json()["detail"][0]["type"]
        not_utf8 = await post(big[:-20] + b"\xff" + big[-20:])
        assert not_utf8.status_code == 400 and "UTF-8" in not_utf8.json()["detail"]
        cache = json.dumps({"items": big_items, "backend": "cache"}).encode()
        assert (await post(cache)).status_code == 422


async def test_a_dead_worker_fails_one_job_and_the_next_call_starts_another(tmp_path):
    async with llm_app(tmp_path, chain="cache,heuristic") as (http, app):
        first = (await http.post("/label", json={"items": distinct_observations(5)})).json()
        assert (await wait_done_async(http, first["job_id"]))["state"] == "done"
        worker = app.state.jobs.worker
        [process] = worker._pool._processes.values()
        process.kill()
        process.join(10)
        items = distinct_observations(12)[5:]
        job = (await http.post("/label", json={"items": items})).json()
        status = await wait_done_async(http, job["job_id"])
        if status["state"] == "failed":  # the pool learnt of the death on this job's page
            assert "label worker process died" in status["error"]
            resumed = await http.post(f"/label/{job['job_id']}/resume")
            assert resumed.status_code == 202
            status = await wait_done_async(http, job["job_id"])
        assert (status["state"], status["done"]) == ("done", 7)
        assert worker._pool is not None and process.pid not in worker._pool._processes
