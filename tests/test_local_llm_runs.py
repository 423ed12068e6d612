"""scripts/local_llm_runs.sh: which of issue 30's long runs a rerun starts, in a checkout in each
state (fake .venv/bin/python and .venv-llm/bin/python record what they were asked to run)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.slow  # runs scripts/local_llm_runs.sh

FAKE_PYTHON = """#!/bin/sh
here="$(dirname "$0")/../.."
# the readiness probe of the local model: ready once the fake server below has started
[ "$1" = "-c" ] && {{ [ -f "$here/llm-started" ]; exit $?; }}
echo "{who} $* OMP=${{OMP_WAIT_POLICY:-}} BASE=${{OPENAI_BASE_URL:-}}" >> "$here/asked.log"
[ "{who}" = llm-python ] && touch "$here/llm-started" && exec sleep 60  # a server: killed
exit 0
"""


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    (tmp_path / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "local_llm_runs.sh", tmp_path / "scripts")
    for venv, who in ((".venv", "oracle-python"), (".venv-llm", "llm-python")):
        bin_dir = tmp_path / venv / "bin"
        bin_dir.mkdir(parents=True)
        (bin_dir / "python").write_text(FAKE_PYTHON.format(who=who))
        (bin_dir / "python").chmod(0o755)
    (tmp_path / "runs").mkdir()
    (tmp_path / "results").mkdir()
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    return tmp_path


def asked(checkout: Path) -> tuple[list[str], list[str]]:
    """What the oracle's Python ran, in order, and what the local model's Python ran (a server
    started in the background and killed when the script ends)."""
    run = subprocess.run(["sh", "scripts/local_llm_runs.sh"], cwd=checkout, capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    log = checkout / "asked.log"
    lines = log.read_text().splitlines() if log.exists() else []
    log.unlink(missing_ok=True)
    (checkout / "llm-started").unlink(missing_ok=True)
    oracle = [line.split(" ", 1)[1] for line in lines if line.startswith("oracle-python ")]
    return oracle, [line.split(" ", 1)[1] for line in lines if line.startswith("llm-python ")]


def modules(lines: list[str]) -> list[str]:
    return [line.split()[1] for line in lines]


def test_a_new_checkout_runs_the_three_in_order_with_the_model_up_for_the_study(
    checkout: Path,
) -> None:
    oracle, llm = asked(checkout)
    assert modules(oracle) == [
        "benchmarks.prompt_variants", "benchmarks.local_llm", "trainer.study"
    ]  # fmt: skip
    (server,) = llm
    assert server.startswith("scripts/llm_server.py --port 8080 --threads 2")
    assert "OMP=PASSIVE" in server
    study = oracle[2]
    assert "studies/prompts_local.toml --parallel 1" in study and "--export results/" in study
    assert "BASE=http://127.0.0.1:8080/v1" in study


def test_published_steps_without_their_records_are_skipped(checkout: Path) -> None:
    for name in ("prompt_variants", "local_llm"):
        (checkout / "benchmarks" / "results" / f"{name}.json").write_text("{}")
    oracle, llm = asked(checkout)
    assert modules(oracle) == ["trainer.study"] and len(llm) == 1
    (checkout / "runs" / "bench" / "local_llm").mkdir(parents=True)  # a record to resume
    assert modules(asked(checkout)[0]) == ["benchmarks.local_llm", "trainer.study"]
    shutil.rmtree(checkout / "runs" / "bench")
    (checkout / "results" / "prompts_local-report.md").write_text("published\n")
    assert asked(checkout) == ([], [])  # everything published, nothing of it here: none redone
    (checkout / "runs" / "studies" / "prompts_local").mkdir(parents=True)  # a study to resume
    oracle, llm = asked(checkout)
    assert modules(oracle) == ["trainer.study"] and len(llm) == 1
