"""Shared fixtures: observations, in-process apps, real oracle servers on loopback, real Redis
servers, the wire-level fake LLMs, and the test tiers (``slow``: see :mod:`tests.helpers.tiers`).

The code behind them is in :mod:`tests.helpers`; ``ROOT``, ``OracleProcess`` and ``free_port``
are also importable from here."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from fakes.local_llm import LocalLLM
from tests.helpers.app import sync_app
from tests.helpers.processes import ROOT, OracleProcess, free_port
from tests.helpers.servers import RedisServer, need_local_llm

__all__ = ["ROOT", "OracleProcess", "distinct_observations", "free_port", "highway_obs"]

# Which tests are slow (by their fixtures, or marked), and the check that no other starts a process;
# pytester runs pytest inside a test (tests/test_tiers.py).
pytest_plugins = ["tests.helpers.tiers", "pytester"]

# The suite's longest tests (half a minute to minutes each on two cores), longest first, started
# before the rest: ``make test`` spreads the suite over pytest-xdist workers, and a long test
# collected last would run alone. (The xdist groups, e.g. test_sweep.py's "ray", are handed out
# before any single test: pytest-xdist orders its work units by their number of tests.)
LONGEST_FIRST = (
    "tests/study/test_async_study.py",
    "tests/study/test_study.py::test_a_study_killed_mid_training_resumes_and_reports",
    "tests/study/test_study_choice_run.py",
    "tests/trainer/test_demo.py",
    "tests/study/test_study_arms.py::test_a_study_of_teaching_arms_trains_evaluates_with_and_",
    "tests/trainer/test_sweep.py",
    "tests/test_bench_async_decisions.py::test_the_bootstrap_and_the_first_model_are_as_before",
    "tests/test_bench_heuristic_driver.py::test_the_drivers_decide_as_they_did_with_the_",
    "tests/oracle_service/test_dashboard_browser.py::test_the_dashboard_shows_what_the_",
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


@pytest.fixture
def redis_server(tmp_path: Path) -> Iterator[RedisServer]:
    """A fresh redis-server of this test's own; stopped at the end."""
    server = RedisServer(tmp_path / "redis").start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def local_llm(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalLLM]:
    """The local LLM (SmolLM2-135M behind llama-cpp-python's OpenAI-compatible server), one for
    the module's tests, on a free port; stopped after them. Its users are slow (tiers.py) and
    belong in one xdist_group, so that one worker starts it once."""
    server = need_local_llm(tmp_path_factory.mktemp("local-llm")).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def app_client(tmp_path: Path) -> Iterator[Callable[..., TestClient]]:
    """Factory: ``app_client(chain="cache,heuristic", ...)`` → a ``TestClient`` on the app
    in-process (its lifespan running until the test ends), cache in ``tmp_path/cache``."""
    with contextlib.ExitStack() as stack:
        yield lambda **settings: stack.enter_context(sync_app(tmp_path, **settings))


# The wire-level fake LLM servers, as fixtures for every test module.
from tests.fakes.fixtures import fake_anthropic, fake_openai  # noqa: E402, F401
