"""The test tiers: which tests are ``slow``, and the check that keeps the fast tier fast.

A test is ``slow`` when it starts a process: an oracle (``python -m oracle_service``), a trainer,
a study or a sweep, a Redis or nginx server, Ray, a label worker's process pool, any command.
Also when it trains (a DQN, the surrogate's models) or drives the simulator for seconds of CPU.
``make test-fast`` (``pytest -m "not slow"``) leaves those out; ``make test`` runs them all.

Two ways a test gets the mark:

* by the fixtures it uses, whatever module it is in: :data:`SLOW_FIXTURES`, the fixtures that
  start servers (their users are marked here, at collection);
* by hand, where a test starts its process itself: ``@pytest.mark.slow`` on it, or
  ``pytestmark = pytest.mark.slow`` on a module whose every test does.

Then the check: a test that is not marked ``slow`` and starts a process anyway fails, naming the
command, so a mark cannot be forgotten and the fast tier stays free of processes. (Training and
long simulation in-process it cannot see: ``--durations`` shows those.)
"""

from __future__ import annotations

import multiprocessing.util
import os
import platform
import subprocess
from collections.abc import Iterator
from typing import Any, NoReturn

import pytest

#: Fixtures that start a process; a test using one (directly or through another fixture) is slow.
SLOW_FIXTURES = frozenset({"oracle_server", "redis_server"})

__all__ = ["SLOW_FIXTURES"]


def pytest_configure(config: pytest.Config) -> None:
    # The standard library's one process it starts lazily and caches: platform.processor()
    # runs ``uname -p`` on first use (the benchmarks' machine line). Asked here, before any test,
    # so that the first test to ask is not blamed for it.
    platform.processor()


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by marks
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if SLOW_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


class StartedAProcess(AssertionError):
    """A test of the fast tier started a process."""


def _refuse(nodeid: str, what: object) -> NoReturn:
    raise StartedAProcess(
        f"{nodeid} starts a process ({what}) but is not marked slow: mark it @pytest.mark.slow "
        "(or its module: pytestmark = pytest.mark.slow); see tests/helpers/tiers.py"
    )


@pytest.fixture(autouse=True)
def _fast_tests_start_no_process(
    request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch
) -> Iterator[None]:
    """For a test not marked ``slow``: any process it starts is an error (subprocess, a
    ``multiprocessing`` spawn or forkserver, a bare fork)."""
    if request.node.get_closest_marker("slow") is not None:
        yield
        return
    nodeid = request.node.nodeid

    def popen(self: subprocess.Popen[Any], args: Any, *rest: Any, **kw: Any) -> NoReturn:
        _refuse(nodeid, args if isinstance(args, str) else " ".join(map(str, args))[:200])

    def spawnv_passfds(path: str, args: Any, passfds: Any) -> NoReturn:
        _refuse(nodeid, f"multiprocessing: {' '.join(map(str, args))[:200]}")

    def fork() -> NoReturn:
        _refuse(nodeid, "os.fork")

    monkeypatch.setattr(subprocess.Popen, "__init__", popen)
    monkeypatch.setattr(multiprocessing.util, "spawnv_passfds", spawnv_passfds)
    monkeypatch.setattr(os, "fork", fork)
    yield
