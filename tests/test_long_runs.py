"""scripts/long_runs.sh: which long measurements a rerun starts, in a checkout in each state
(a fake .venv/bin/python records what it was asked to run)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.slow  # runs scripts/long_runs.sh

FAKE_PYTHON = """#!/bin/sh
echo "$*" >> "$(dirname "$0")/../../asked.log"
"""


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    (tmp_path / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "long_runs.sh", tmp_path / "scripts")
    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    (bin_dir / "python").write_text(FAKE_PYTHON)
    (bin_dir / "python").chmod(0o755)
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "thesis-report.md").write_text("published\n")
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    return tmp_path


def asked(checkout: Path) -> list[str]:
    run = subprocess.run(["sh", "scripts/long_runs.sh"], cwd=checkout, capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    log = checkout / "asked.log"
    return [line.split()[1] for line in log.read_text().splitlines()] if log.exists() else []


def publish_calls(checkout: Path, finished: bool = True, paced: bool = True) -> None:
    args = '"args": {"pace": "0.25"}, ' if paced else '"args": {}, '
    text = "{" + args + ('"main": {}}' if finished else '"main": {}, "replay": "not finished"}')
    (checkout / "benchmarks" / "results" / "async_teacher.json").write_text(text)


def test_a_new_checkout_with_everything_published_runs_only_the_async_study(checkout: Path) -> None:
    publish_calls(checkout)
    assert asked(checkout) == ["trainer.study"]  # studies resume or skip on their own


def test_bench_calls_runs_when_unpublished_or_unfinished_or_unpaced_or_its_run_is_here(
    checkout: Path,
) -> None:
    assert asked(checkout) == ["benchmarks.async_teacher", "trainer.study"]
    (checkout / "asked.log").unlink()
    publish_calls(checkout, finished=False)
    assert asked(checkout) == ["benchmarks.async_teacher", "trainer.study"]
    (checkout / "asked.log").unlink()
    publish_calls(checkout, paced=False)  # from before --pace: the even pace, redone
    assert asked(checkout) == ["benchmarks.async_teacher", "trainer.study"]
    (checkout / "asked.log").unlink()
    publish_calls(checkout)
    (checkout / "runs" / "bench" / "async_teacher").mkdir(parents=True)  # a run to resume
    assert asked(checkout) == ["benchmarks.async_teacher", "trainer.study"]


def test_what_if_runs_once_per_finished_bench_calls_run(checkout: Path) -> None:
    publish_calls(checkout)
    done = checkout / "runs" / "bench" / "async_teacher" / "result.json"
    done.parent.mkdir(parents=True)
    done.write_text("{}")
    assert asked(checkout) == ["benchmarks.async_teacher.what_if", "trainer.study"]
    what_if = checkout / "runs" / "bench" / "async_teacher-what-if" / "result.json"
    what_if.parent.mkdir(parents=True)
    what_if.write_text("{}")  # as the fake did not
    (checkout / "asked.log").unlink()
    assert asked(checkout) == ["trainer.study"]  # bench-calls done, what_if newer than it
    subprocess.run(["touch", "-d", "2099-01-01", str(done)], check=True)  # bench-calls redone
    (checkout / "asked.log").unlink()
    assert asked(checkout) == ["benchmarks.async_teacher.what_if", "trainer.study"]
