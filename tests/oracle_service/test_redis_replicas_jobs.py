"""Label jobs shared by oracle replicas on one Redis (issue 16): real ``python -m oracle_service``
processes with ``ORACLE_STORE`` on a real redis-server, the fake Claude on loopback.

Each replica has a cache directory of its own (the product's configuration: replicas on
different hosts): the answer cache and the budget ledger are in Redis with the jobs, so the
answers a killed replica got from the LLM reach its successor through the shared cache.
"""

from __future__ import annotations

import time
from collections import Counter

import httpx
import pytest

from fakes import FakeAnthropic
from oracle_service.store.connection import connect, key
from tests.conftest import distinct_observations
from tests.helpers.jobs import results, wait_done
from tests.helpers.llm import DECIDE, claude_env
from tests.helpers.waits import wait_for

pytestmark = pytest.mark.integration

CONCURRENCY = 2  # ORACLE_LABEL_CONCURRENCY of every replica


def replicas(oracle_server, tmp_path, n: int, **env: str) -> list:
    """``n`` replicas on one Redis, each with its own ``ORACLE_CACHE_DIR``."""
    return [oracle_server(**env, ORACLE_CACHE_DIR=str(tmp_path / f"cache-{i}")) for i in range(n)]


def replica_env(redis_url: str, **more: str) -> dict[str, str]:
    return {
        "ORACLE_STORE": redis_url,
        "ORACLE_JOB_LEASE_S": "1.5",
        "ORACLE_LABEL_CONCURRENCY": str(CONCURRENCY),
        **more,
    }


def status(url: str, job_id: str) -> dict:
    response = httpx.get(f"{url}/label/{job_id}", timeout=30)
    assert response.status_code == 200, response.text
    return response.json()


def lease_takes(servers: list, job_id: str) -> int:
    """How many times a replica took the job's lease, from the replicas' logs."""
    taken = f"label job {job_id}: lease taken by"
    return sum(s.log_path.read_text(errors="replace").count(taken) for s in servers)


def test_a_job_posted_on_one_replica_is_served_by_another(oracle_server, redis_server, tmp_path):
    env = replica_env(redis_server.url, ORACLE_CHAIN="cache,heuristic")
    a, b = replicas(oracle_server, tmp_path, 2, **env)
    items = distinct_observations(40)
    accepted = httpx.post(f"{a.url}/label", json={"items": items, "backend": "heuristic"})
    assert accepted.status_code == 202
    job_id = accepted.json()["job_id"]
    first = status(b.url, job_id)  # at once, on the other replica
    assert first["total"] == 40 and first["backend"] == "heuristic"
    final = wait_done(b.url, job_id, timeout=90)
    assert (final["state"], final["done"], final["failed"]) == ("done", 40, 0)
    on_b, on_a = results(b.url, job_id), results(a.url, job_id)
    assert [r["index"] for r in on_b] == list(range(40)) and on_a == on_b
    assert {r["source"] for r in on_b} == {"heuristic"}
    assert status(a.url, job_id) == final
    # The other label routes on the other replica: 404 for no such job, 409 for a job that is
    # not failed (only a failed job resumes).
    assert httpx.get(f"{b.url}/label/nope").status_code == 404
    assert httpx.get(f"{b.url}/label/nope/results").status_code == 404
    assert httpx.post(f"{b.url}/label/{job_id}/resume").status_code == 409


@pytest.mark.timeout(300)
def test_a_job_whose_replica_is_sigkilled_completes_on_another(
    oracle_server, redis_server, tmp_path
):
    n = 30
    with FakeAnthropic(answer=DECIDE, latency=0.15) as fake:
        # A prompt a killed replica was asking is asked by another 3 s later, not 10.
        env = replica_env(redis_server.url, **claude_env(fake, ORACLE_FLIGHT_LOCK_S="3"))
        three = replicas(oracle_server, tmp_path, 3, **env)
        items = distinct_observations(n)
        job_id = httpx.post(
            f"{three[0].url}/label", json={"items": items, "backend": "claude"}, timeout=30
        ).json()["job_id"]
        redis = connect(redis_server.url, decode_responses=True)
        lease = key("job", "{" + job_id + "}", "lease")  # as oracle_service.jobs.redis names it
        deadline = time.monotonic() + 60
        while status(three[1].url, job_id)["done"] < 8:  # mid-job: seen from another replica
            assert time.monotonic() < deadline
            time.sleep(0.02)
        holder = redis.get(lease)
        assert holder is not None, "a running job has a lease"
        pid = int(holder.rsplit("-", 2)[1])  # the replica id: host-pid-random
        (running,) = [r for r in three if r.proc is not None and r.proc.pid == pid]
        running.stop(sig="kill")
        done_at_kill = status(three[0].url if running is not three[0] else three[1].url,
                              job_id)["done"]  # fmt: skip
        survivors = [r.url for r in three if r is not running]

        final = wait_done(survivors, job_id, timeout=90)
        # released when the job ended; the release can follow the final state a moment later
        # (a read at once found the lease still held once, on a fresh clone under -n 3)
        release_by = time.monotonic() + 5
        while (successor := redis.get(lease)) is not None and time.monotonic() < release_by:
            time.sleep(0.05)
        labeled = [results(url, job_id) for url in survivors]
        # The calls the killed replica left on the fake finish there.
        wait_for(lambda: fake.in_flight == 0, what="the fake's calls ended", timeout=30)
        redis.close()
    handovers = lease_takes(three, job_id) - 1  # the kill's, and any lease lost to a stall
    assert (final["state"], final["done"], final["failed"]) == ("done", n, 0)
    assert 8 <= done_at_kill < n and successor is None
    for rows in labeled:  # nothing lost, nothing twice, the same on every replica
        assert [r["index"] for r in rows] == list(range(n))
        assert rows == labeled[0] and {r["label"] for r in rows} == {"SLOWER"}
    # What was recorded before the kill is never asked again; the only prompts asked twice
    # are those in flight when the job changed hands (at most the label concurrency each
    # time): the fake may have answered them just before the replica died, unrecorded, so the
    # successor asks again. The job changes hands at the kill, and again whenever a replica
    # lost its lease to a stall longer than the lease (a loaded machine).
    assert 1 <= handovers <= 4  # more would be leases lost for no reason
    asked = Counter(r["messages"][0]["content"] for r in fake.requests if r.get("messages"))
    twice = [count for count in asked.values() if count > 1]
    assert len(asked) == n and len(twice) <= CONCURRENCY * handovers
    assert all(c <= 1 + handovers for c in twice)
    assert n <= fake.ok_calls <= n + sum(count - 1 for count in twice)
