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
from collections.abc import Callable, Iterator
from typing import Any

import pytest

#: Fixtures that start a process; a test using one (directly or through another fixture) is slow.
SLOW_FIXTURES = frozenset({"oracle_server", "redis_server", "local_llm"})

__all__ = ["SLOW_FIXTURES"]


class StartedAProcess(AssertionError):
    """A test of the fast tier started a process."""


class _Guard:
    """Process starts (``subprocess.Popen``, a ``multiprocessing`` spawn or forkserver, a bare
    ``os.fork``), refused while a test not marked ``slow`` runs: its setup (the fixtures of any
    scope it makes), its call and its teardown."""

    def __init__(self) -> None:
        self.running: str | None = None  # the node id of the fast test that runs now
        self.popen_init = subprocess.Popen.__init__
        self.spawnv_passfds = multiprocessing.util.spawnv_passfds
        self.fork = os.fork

    def check(self, what: Callable[[], str]) -> None:
        if self.running is not None:
            raise StartedAProcess(
                f"{self.running} starts a process ({what()[:200]}) but is not marked slow: mark "
                "it @pytest.mark.slow (or its module: pytestmark = pytest.mark.slow); see "
                "tests/helpers/tiers.py"
            )

    def install(self) -> None:
        guard = self

        def popen(self: subprocess.Popen[Any], args: Any, *rest: Any, **kw: Any) -> None:
            guard.check(lambda: args if isinstance(args, str) else " ".join(map(str, args)))
            guard.popen_init(self, args, *rest, **kw)

        def spawnv_passfds(path: Any, args: Any, passfds: Any) -> int:
            guard.check(lambda: "multiprocessing: " + " ".join(map(str, args)))
            return guard.spawnv_passfds(path, args, passfds)

        def fork() -> int:
            guard.check(lambda: "os.fork")
            return guard.fork()

        subprocess.Popen.__init__ = popen
        multiprocessing.util.spawnv_passfds = spawnv_passfds
        os.fork = fork

    def uninstall(self) -> None:
        subprocess.Popen.__init__ = self.popen_init
        multiprocessing.util.spawnv_passfds = self.spawnv_passfds
        os.fork = self.fork


_GUARD = pytest.StashKey[_Guard]()  # one a session (a test may run pytest inside: pytester)


def pytest_configure(config: pytest.Config) -> None:
    # The standard library's one process it starts lazily and caches: platform.processor()
    # runs ``uname -p`` on first use (the benchmarks' machine line). Asked here, before any test,
    # so that the first test to ask is not blamed for it.
    platform.processor()
    config.stash[_GUARD] = guard = _Guard()
    guard.install()


def pytest_unconfigure(config: pytest.Config) -> None:
    if _GUARD in config.stash:
        config.stash[_GUARD].uninstall()


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by marks
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if SLOW_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    guard = item.config.stash[_GUARD]
    guard.running = None if item.get_closest_marker("slow") else item.nodeid
    try:
        return (yield)
    finally:
        guard.running = None
