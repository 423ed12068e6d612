"""The Redis job store on a real redis-server: the JobStore interface, each item recorded at
most once under concurrency, and leases (expiry, takeover, renewal by the holder only)."""

from __future__ import annotations

import json
import threading
import time

import pytest

from oracle_service.redis_job_store import RedisJobStore
from oracle_service.store.connection import RedisStore

pytestmark = pytest.mark.integration


def open_store(url: str) -> RedisJobStore:
    """A job store on a connection of its own (a replica's :class:`RedisStore`)."""
    return RedisJobStore(RedisStore(url))


@pytest.fixture
def store(redis_server):
    s = open_store(redis_server.url)
    yield s
    s.redis_store.close()


def items(n: int) -> list[str]:
    return [json.dumps({"n": i}) for i in range(n)]


def test_a_job_is_stored_paged_recorded_and_finished(store):
    job_id = store.create(items(2500), "claude", "online")  # more than one CHUNK
    assert store.running() == [job_id]
    status = store.status(job_id)
    assert (status.state, status.total, status.done, status.failed) == ("running", 2500, 0, 0)
    assert (status.backend, status.mode, status.finished, status.error) == (
        "claude",
        "online",
        None,
        None,
    )
    first = store.pending(job_id, -1, 3)
    assert first == [(0, '{"n": 0}'), (1, '{"n": 1}'), (2, '{"n": 2}')]
    assert [i for i, _ in store.pending(job_id, 2497)] == [2498, 2499]

    store.record(job_id, [(0, 4, "SLOWER", "claude"), (2, 3, "FASTER", "cache")], [(1, "nope")])
    assert [i for i, _ in store.pending(job_id, -1, 2)] == [3, 4]
    status = store.status(job_id)
    assert (status.done, status.failed) == (2, 1)
    assert list(store.results(job_id)) == [
        {"index": 0, "action": 4, "label": "SLOWER", "source": "claude"},
        {"index": 2, "action": 3, "label": "FASTER", "source": "cache"},
    ]
    store.set_batch(job_id, "msgbatch_1")
    assert store.job(job_id)["batch_id"] == "msgbatch_1"

    assert not store.reopen(job_id)  # running, not failed
    store.finish(job_id, "failed", "StorageFull: no room")
    assert store.running() == []
    status = store.status(job_id)
    assert status.state == "failed" and status.error == "StorageFull: no room"
    assert status.finished is not None
    assert store.reopen(job_id)
    assert store.running() == [job_id] and store.status(job_id).error is None
    assert store.job("nope") is None and store.status("nope") is None


def test_results_are_read_in_pages_in_index_order(store):
    job_id = store.create(items(2300), None, "online")
    done = [(i, i % 5, "IDLE", "heuristic") for i in range(2300)]
    store.record(job_id, done[1200:])  # out of order, in two writes
    store.record(job_id, done[:1200])
    out = list(store.results(job_id))
    assert [r["index"] for r in out] == list(range(2300))
    assert store.pending(job_id) == []


def test_each_item_is_recorded_once_under_concurrency(redis_server, store):
    """Eight writers (threads, each with its own client) record overlapping results of the
    same items at once: each item keeps exactly one result, and the counts equal the items."""
    n = 400
    job_id = store.create(items(n), None, "online")
    barrier = threading.Barrier(8)

    def writer(w: int) -> None:
        own = open_store(redis_server.url)
        barrier.wait()
        for start in range(0, n, 50):
            page = range(start, start + 50)
            if w % 2:
                own.record(job_id, [], [(i, f"writer {w}") for i in page])
            else:
                own.record(job_id, [(i, w % 5, "IDLE", f"writer-{w}") for i in page])
        own.redis_store.close()

    threads = [threading.Thread(target=writer, args=(w,)) for w in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    status = store.status(job_id)
    results = list(store.results(job_id))
    failed = store.redis.hgetall(store._key(job_id, "failed"))
    assert status.done + status.failed == n
    assert status.done == len(results) and status.failed == len(failed)
    indices = [r["index"] for r in results] + [int(i) for i in failed]
    assert sorted(indices) == list(range(n))  # every item once, none twice
    assert store.pending(job_id) == []


def test_a_lease_is_held_by_one_expires_and_is_taken_over(store):
    job_id = store.create(items(3), None, "online")
    assert store.acquire(job_id, "replica-a", 300)
    assert not store.acquire(job_id, "replica-b", 300)  # held
    assert not store.acquire(job_id, "replica-a", 300)  # a task of a's does not take it twice
    assert store.holder(job_id) == "replica-a"
    assert store.renew(job_id, "replica-a", 300)
    assert not store.renew(job_id, "replica-b", 300)  # only the holder renews
    store.release(job_id, "replica-b")  # nor releases
    assert store.holder(job_id) == "replica-a"

    deadline = time.monotonic() + 10
    while store.holder(job_id) is not None:  # a stops renewing (killed): the lease expires
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert not store.renew(job_id, "replica-a", 300)  # too late for a
    assert store.acquire(job_id, "replica-b", 5000)  # b takes over
    assert store.holder(job_id) == "replica-b"
    assert not store.renew(job_id, "replica-a", 300)
    store.release(job_id, "replica-b")
    assert store.holder(job_id) is None


def test_a_job_is_invisible_until_written_whole(redis_server, store):
    """``create`` makes the job visible last: while its items are being written no other
    replica sees a job (a crash then leaves no half job to run)."""
    seen: list[list[str]] = []
    stop = threading.Event()
    reader = open_store(redis_server.url)

    def watch() -> None:
        while not stop.is_set():
            for job_id in reader.running():
                total = reader.status(job_id).total
                seen.append([job_id, str(len(reader.pending(job_id))), str(total)])

    t = threading.Thread(target=watch)
    t.start()
    job_id = store.create(items(20_000), None, "online")
    time.sleep(0.2)
    stop.set()
    t.join()
    reader.redis_store.close()
    assert seen, "the job never became visible"
    assert all(s == [job_id, "20000", "20000"] for s in seen)
