"""Shared fixtures: observations, in-process apps, and real oracle servers on loopback."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

ROOT = Path(__file__).resolve().parent.parent

# The suite's longest tests (minutes each on two cores), started first: ``make test`` spreads
# the suite over pytest-xdist workers, and a long test collected last would run alone.
LONGEST_FIRST = (
    "tests/study/test_study.py::test_a_study_killed_mid_training_resumes_and_reports",
    "tests/trainer/test_demo.py",
    "tests/trainer/test_sweep.py",
    "tests/study/test_async_study.py",
    "tests/study/test_async_run.py",
    "tests/trainer/test_resilience.py",
    "tests/trainer/test_overlap.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        starts = (i for i, prefix in enumerate(LONGEST_FIRST) if item.nodeid.startswith(prefix))
        return next(starts, len(LONGEST_FIRST))

    items.sort(key=rank)  # stable: the rest keep their order


def highway_obs(
    ego_y: float = 4.0, speed: float = 25.0, others: list[list[float]] | None = None, **kw: Any
) -> dict[str, Any]:
    """A highway observation body: ego at x=100, ``others`` as relative rows."""
    rows = [[1.0, 100.0, ego_y, speed, 0.0]]
    rows += others if others is not None else [[1.0, 30.0, 0.0, -5.0, 0.0]]
    return {"env": "highway", "kinematics": rows, **kw}


def distinct_observations(n: int) -> list[dict[str, Any]]:
    """``n`` observations that round to different prompts (leader gaps 10 m apart)."""
    return [
        highway_obs(others=[[1.0, 15.0 + 10.0 * i, 0.0, -2.0, 0.0]], last_action="IDLE")
        for i in range(n)
    ]


class OracleProcess:
    """``python -m oracle_service`` on a free loopback port, with its own environment, started
    through ``launcher`` (a command prefix, e.g. ``unshare --pid --fork``) when one is given."""

    def __init__(self, env: dict[str, str], log_path: Path, launcher: tuple[str, ...] = ()) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = env
        self.log_path = log_path
        self.launcher = launcher
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, timeout: float = 120.0) -> OracleProcess:
        full_env = {**os.environ, **self.env}
        for name in ("ORACLE_API_KEY", "ORACLE_ADMIN_KEY", "ANTHROPIC_API_KEY", "ORACLE_CHAIN"):
            if name not in self.env:
                full_env.pop(name, None)
        log = self.log_path.open("ab")
        self.proc = subprocess.Popen(
            [
                *self.launcher,
                sys.executable,
                "-m",
                "oracle_service",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
            ],
            cwd=ROOT,
            env=full_env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        headers = {"X-API-Key": self.env["ORACLE_API_KEY"]} if "ORACLE_API_KEY" in self.env else {}
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"oracle exited with {self.proc.returncode}:\n{self.log()}")
            try:
                if httpx.get(self.url + "/ready", headers=headers, timeout=1).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        raise RuntimeError(f"oracle not ready after {timeout}s:\n{self.log()}")

    def stop(self, sig: str = "term") -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        if sig == "kill":
            self.proc.kill()
        else:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:]


@pytest.fixture
def oracle_server(tmp_path: Path) -> Iterator[Callable[..., OracleProcess]]:
    """Factory: ``oracle_server(ORACLE_CHAIN="cache,heuristic", ...)`` → a started server."""
    started: list[OracleProcess] = []

    def start(**env: str) -> OracleProcess:
        env.setdefault("ORACLE_CACHE_DIR", str(tmp_path / "cache"))
        server = OracleProcess(env, tmp_path / f"oracle-{len(started)}.log")
        started.append(server)
        return server.start()

    yield start
    for server in started:
        server.stop()


# The wire-level fake LLM servers, as fixtures for every test module.
from tests.fakes.fixtures import fake_anthropic, fake_openai  # noqa: E402, F401

# Real servers of the tests' own (Debian's redis-server), as fixtures for every test module.
from tests.servers import free_port, redis_server  # noqa: E402, F401
