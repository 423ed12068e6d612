"""The test tiers of ``tests/helpers/tiers.py``, run on a small suite of their own (pytester):
a test that starts a process unmarked fails naming it, in its body or in a fixture of any
scope; a marked one runs; the users of the server fixtures are slow without a mark, so that
``-m "not slow"`` (``make test-fast``) leaves them out."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow  # the suite under test starts processes

SUITE = """
import multiprocessing
import subprocess
import sys

import pytest


@pytest.fixture(scope="module")
def started_once():
    return subprocess.run(["true"], check=True).returncode


@pytest.fixture
def redis_server():  # the name is what marks its users
    return "redis://nowhere"


def test_pure():
    assert sum(range(4)) == 6


def test_runs_a_command():
    subprocess.run([sys.executable, "-c", "pass"], check=True)


def test_its_module_fixture_does(started_once):
    assert started_once == 0


def _child():
    pass


def test_spawns_a_worker():
    process = multiprocessing.get_context("spawn").Process(target=_child)
    process.start()
    process.join()


@pytest.mark.slow
def test_marked_runs_a_command():
    assert subprocess.run(["true"]).returncode == 0


def test_uses_a_server_fixture(redis_server):
    assert redis_server
"""


def _run(pytester: pytest.Pytester, *args: str) -> pytest.RunResult:
    pytester.makepyfile(test_suite=SUITE)
    return pytester.runpytest("-p", "tests.helpers.tiers", "-p", "no:cacheprovider", *args)


def test_unmarked_tests_that_start_a_process_fail_naming_it(pytester: pytest.Pytester) -> None:
    result = _run(pytester, "-rfE")
    result.assert_outcomes(passed=3, failed=2, errors=1)  # the module fixture's: an error
    for name in ("test_runs_a_command", "test_its_module_fixture_does", "test_spawns_a_worker"):
        result.stdout.fnmatch_lines([f"*test_suite.py::{name} starts a process*not marked slow*"])
    result.stdout.fnmatch_lines(["*starts a process (true)*", "*multiprocessing: *"])


def test_the_fast_tier_leaves_out_the_marked_and_the_server_fixtures_users(
    pytester: pytest.Pytester,
) -> None:
    result = _run(pytester, "-m", "not slow", "-v")
    result.assert_outcomes(passed=1, failed=2, errors=1, deselected=2)
    result.stdout.no_fnmatch_line("*test_marked_runs_a_command*")
    result.stdout.no_fnmatch_line("*test_uses_a_server_fixture*")
