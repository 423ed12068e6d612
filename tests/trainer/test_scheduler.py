"""``trainer.launch.run_jobs``, the one scheduler of the launcher and the study."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from trainer.launch import Job, run_jobs

pytestmark = pytest.mark.slow  # the scheduler's job processes


def quick(out: Path, name: str, code: int = 0) -> Job:
    return Job(name, out / name, [sys.executable, "-c", f"raise SystemExit({code})"])


def test_a_freed_slot_takes_the_next_job_without_waiting_for_the_refresh(tmp_path):
    jobs = [quick(tmp_path, f"j{i}") for i in range(3)]
    tables: list[str] = []
    started = time.monotonic()
    failed = run_jobs(
        jobs, 1, refresh=120.0, render=lambda rows: tables.append(" ".join(s for *_, s in rows))
    )
    # One at a time, each started as soon as the one before ended: far less than one refresh.
    assert failed == [] and time.monotonic() - started < 60.0
    assert tables[-1] == "done done done"
    assert all((job.out / "train.log").is_file() for job in jobs)


def test_failed_jobs_are_named_and_the_rest_still_run(tmp_path, capsys):
    jobs = [quick(tmp_path, "ok"), quick(tmp_path, "bad", code=3), quick(tmp_path, "ok2")]
    assert run_jobs(jobs, 2, refresh=0.1, render=lambda rows: "") == ["bad"]
    assert "bad failed with exit code 3" in capsys.readouterr().out


def test_parallel_must_be_positive(tmp_path):
    with pytest.raises(ValueError, match="parallel must be >= 1"):
        run_jobs([quick(tmp_path, "x")], 0)
