"""The stores' shared pieces: a full disk recognised, noticed once a minute; the answer cache's
writes behind the requests (the full-disk behaviour over HTTP is in test_disk_full.py)."""

from __future__ import annotations

import asyncio
import errno
import logging
import sqlite3

import pytest

from oracle_service.cache import AnswerCache
from oracle_service.contract.schemas import Action
from oracle_service.errors import StorageFull
from oracle_service.links.base import Answer
from oracle_service.storage import DiskFullNotice, is_disk_full, needs_space


def test_a_full_disk_is_recognised_and_named(tmp_path):
    assert is_disk_full(sqlite3.OperationalError("database or disk is full"))
    assert is_disk_full(OSError(errno.ENOSPC, "No space left on device"))
    assert not is_disk_full(sqlite3.OperationalError("database is locked"))
    assert not is_disk_full(OSError(errno.EACCES, "Permission denied"))
    with pytest.raises(StorageFull, match=r"is full: could not write the ledger"):
        with needs_space("the ledger", tmp_path):
            raise sqlite3.OperationalError("database or disk is full")
    with pytest.raises(sqlite3.OperationalError, match="locked"):  # anything else passes through
        with needs_space("the ledger", tmp_path):
            raise sqlite3.OperationalError("database is locked")


def test_the_notice_counts_every_lost_write_and_logs_once_an_interval(caplog):
    notice = DiskFullNotice("answers", logging.getLogger("test"), interval=3600.0)
    with caplog.at_level(logging.ERROR, logger="test"):
        for _ in range(50):
            notice.lost_write(OSError(errno.ENOSPC, "full"))
    assert notice.lost == 50
    assert len(caplog.records) == 1 and "disk full: answers not written" in caplog.text


def test_answers_are_written_behind_many_to_a_write_and_the_request_never_waits(tmp_path):
    """A burst of answers (a label job's) is in the memory front at once and reaches the disk
    in a few writes of many answers, made off the request's path; an LLM's answer is on disk
    before set() returns (it cost money); another process finds them all."""

    async def body() -> None:
        cache = AnswerCache(tmp_path)
        other = AnswerCache(tmp_path, memory_entries=0)  # another process's view: the disk only
        assert cache._store is not None
        writes: list[int] = []
        put = cache._store.put_many

        async def counted(records):
            writes.append(len(records))
            await put(records)

        cache._store.put_many = counted
        heuristic = Answer(Action.SLOWER, source="heuristic", model="heuristic")
        for i in range(300):
            cache.set(f"h{i}", heuristic)
        cache.set("c", Answer(Action.IDLE, source="claude", model="claude:m"))
        assert writes == []  # set() returned before any heuristic answer was written
        (paid,) = await other.aget_many(["c"])  # the LLM's: on disk before set() returned
        assert paid is not None and paid.source == "claude"
        assert (await cache.aget_many(["h299"]))[0] == heuristic  # from memory meanwhile
        await cache.flush()
        assert sum(writes) == 300 and len(writes) <= 2  # many answers to a write
        found = await other.aget_many([f"h{i}" for i in range(300)] + ["c"])
        assert all(a is not None for a in found) and found[-1].source == "claude"
        await cache.aclose()
        await other.aclose()

    asyncio.run(body())


def test_batched_writes_reach_the_disk_at_the_end_in_one_go(tmp_path):
    """Within ``batched()`` nothing is written (no lock held while the block computes); at its
    end every answer is on disk, where another process's cache finds it."""

    async def body() -> None:
        cache = AnswerCache(tmp_path)
        other = AnswerCache(tmp_path, memory_entries=0)  # reads the disk only, as another process
        answers = {
            f"sha256:{i:x}": Answer(Action.FASTER, source="heuristic", model="h") for i in range(5)
        }
        async with cache.batched():
            for key, answer in answers.items():
                cache.set(key, answer)
            assert cache.cached("sha256:0") is not None  # the process's memory has it at once
            assert await other.aget_many(list(answers)) == [None] * 5  # the disk not yet
        assert all(a.action is Action.FASTER for a in await other.aget_many(list(answers)))
        await cache.aclose()
        await other.aclose()

    asyncio.run(body())
