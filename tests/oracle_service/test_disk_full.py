"""A full disk under the cache directory: a real tmpfs, filled, behind a real server.

The cache directory is a tiny tmpfs mounted for the test (the tests run as root, here and in
CI; where ``mount`` is refused the test is skipped, saying why).
"""

from __future__ import annotations

import errno
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from benchmarks.label_latency import random_scenes
from tests.conftest import distinct_observations, highway_obs
from tests.helpers.jobs import submit, wait_done

ITEMS = 20_000
CACHE_NOTICE = "disk full: answers to the cache not written"


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs (needs root): {done.stderr.strip() or done.returncode}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def fill(directory: Path) -> Path:
    """Write ``directory/filler`` until the disk refuses another byte."""
    path = directory / "filler"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        for chunk in (1 << 20, 4096, 1):
            block = b"\0" * chunk
            try:
                while True:
                    os.write(fd, block)
            except OSError as exc:
                if exc.errno != errno.ENOSPC:
                    raise
    finally:
        os.close(fd)
    return path


def free_bytes(directory: Path) -> int:
    st = os.statvfs(directory)
    return st.f_bavail * st.f_frsize


def test_a_full_disk_is_507_fails_the_running_job_and_the_job_resumes(tiny_disk, oracle_server):
    server = oracle_server(
        ORACLE_CACHE_DIR=str(tiny_disk),
        ORACLE_CHAIN="cache,heuristic",
        ORACLE_ADMIN_KEY="adm",
        ORACLE_MAX_BODY_BYTES=str(64 * 1024 * 1024),
    )
    with httpx.Client(base_url=server.url, timeout=60) as http:
        cached = highway_obs()
        assert http.post("/recommend", json=cached).status_code == 200
        job_id = submit(http, random_scenes(ITEMS, seed=2))
        while (status := http.get(f"/label/{job_id}").json())["done"] < 500:
            assert status["state"] == "running", status
            time.sleep(0.02)

        filler = fill(tiny_disk)
        deadline = time.monotonic() + 60
        while (status := http.get(f"/label/{job_id}").json())["state"] == "running":
            assert time.monotonic() < deadline, f"job still running on a full disk: {status}"
            time.sleep(0.1)
        assert status["state"] == "failed", status
        assert "full" in status["error"] and status["done"] < ITEMS

        fill(tiny_disk)  # whatever SQLite freed meanwhile
        refused = http.post("/label", json={"items": distinct_observations(3)})
        assert refused.status_code == 507 and "full" in refused.json()["detail"], refused.text
        fill(tiny_disk)  # what the refused job's log gave back
        budget = http.put("/budget", json={"limit_usd": 5.0}, headers={"X-Admin-Key": "adm"})
        assert budget.status_code == 507 and "full" in budget.json()["detail"], budget.text
        # A resume on a disk still full is refused, not accepted to fail again at once.
        fill(tiny_disk)
        early = http.post(f"/label/{job_id}/resume")
        assert early.status_code == 507 and "full" in early.json()["detail"], early.text
        assert http.get(f"/label/{job_id}").json()["state"] == "failed"
        for answer in (refused, budget, early):  # where the disk is, not shown
            assert str(tiny_disk) not in answer.text and "cache directory" in answer.text
        for body in [cached, *distinct_observations(20)]:  # cache misses go down the chain
            answer = http.post("/recommend", json=body)
            assert answer.status_code == 200, answer.text
        misses = random_scenes(3000, seed=3)  # enough to outgrow what SQLite had spare
        for start in range(0, len(misses), 1000):
            batch = http.post("/recommend/batch", json={"items": misses[start : start + 1000]})
            assert batch.status_code == 200, batch.text
        assert http.get("/health").status_code == 200

        filler.unlink()
        resumed = http.post(f"/label/{job_id}/resume")
        assert resumed.status_code == 202, resumed.text
        assert resumed.json()["state"] == "running"
        status = wait_done(http, job_id)
        again = http.post(f"/label/{job_id}/resume")
        labeled = http.get(f"/label/{job_id}/results").text.splitlines()
        assert http.post("/label/nope/resume").status_code == 404
    assert (status["state"], status["done"], status["failed"]) == ("done", ITEMS, 0)
    assert len(labeled) == ITEMS
    assert again.status_code == 409 and "done" in again.json()["detail"]
    # A notice a minute (one, or two on a slow machine) for thousands of lost cache writes, not
    # a warning per request.
    assert 1 <= server.log_path.read_text().count(CACHE_NOTICE) <= 2


def test_a_refused_job_gives_its_write_ahead_log_back(tiny_disk, oracle_server):
    """A job too big for what is left is refused (507), and what SQLite wrote of it before the
    disk refused goes with it: the volume is as free as before (it kept 2.8 MB)."""
    server = oracle_server(
        ORACLE_CACHE_DIR=str(tiny_disk),
        ORACLE_CHAIN="cache,heuristic",
        ORACLE_MAX_BODY_BYTES=str(64 * 1024 * 1024),
    )
    with httpx.Client(base_url=server.url, timeout=60) as http:
        assert http.post("/recommend", json=highway_obs()).status_code == 200
        filler = fill(tiny_disk)
        os.truncate(filler, filler.stat().st_size - 3_000_000)  # 3 MB left
        free = free_bytes(tiny_disk)
        refused = http.post("/label", json={"items": random_scenes(ITEMS, seed=4)})  # 8 MB
        assert refused.status_code == 507 and "full" in refused.json()["detail"], refused.text
        log = tiny_disk / "jobs.sqlite3-wal"
        assert not log.exists() or log.stat().st_size == 0
        assert free_bytes(tiny_disk) >= free - 256 * 1024
        job_id = submit(http, distinct_observations(3))  # the room serves the next job
        status = wait_done(http, job_id)
    assert (status["state"], status["done"]) == ("done", 3)
