"""The stores' shared pieces: a full disk recognised, noticed once a minute; deferred cache
writes (the full-disk behaviour over HTTP is in test_disk_full.py)."""

from __future__ import annotations

import errno
import logging
import sqlite3

import pytest

from oracle_service.backends.base import Answer
from oracle_service.backends.cache import AnswerCache, deferring_writes
from oracle_service.errors import StorageFull
from oracle_service.schemas import Action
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


def test_deferred_writes_reach_the_disk_and_llm_answers_never_wait(tmp_path):
    cache = AnswerCache(tmp_path)
    other = AnswerCache(tmp_path, memory_entries=0)  # another process's view: the disk only
    heuristic = Answer(Action.SLOWER, source="heuristic", model="heuristic")
    claude = Answer(Action.IDLE, source="claude", model="claude:m")
    with deferring_writes():
        for i in range(300):
            cache.set(f"h{i}", heuristic)
        cache.set("c", claude)
        assert other.get("c") == claude  # written before set() returned
        assert cache.get("h299") == heuristic  # served from memory meanwhile
    cache.close()  # flushes what is queued
    assert all(other.get(f"h{i}") == heuristic for i in range(300))
    other.close()


def test_batched_writes_reach_the_disk_at_the_end_in_one_go(tmp_path):
    """Within ``batched()`` nothing is written (no lock held while the block computes); at its
    end every answer is on disk, where another process's cache finds it."""
    cache = AnswerCache(tmp_path)
    other = AnswerCache(tmp_path, memory_entries=0)  # reads the disk only, as another process
    answers = {
        f"sha256:{i:x}": Answer(Action.FASTER, source="heuristic", model="h") for i in range(5)
    }
    with cache.batched():
        for key, answer in answers.items():
            cache.set(key, answer)
        assert cache.get("sha256:0") is not None  # the process's own memory has it at once
        assert all(other.get(key) is None for key in answers)  # the disk does not, yet
    assert all(other.get(key).action is Action.FASTER for key in answers)
    cache.close()
    other.close()
