"""The distiller and ``surrogate.refit`` on the log the oracle writes (issue 27, items 2 and 3):
they read it through the oracle's own reader, against the schema the oracle writes it with.
Requests without the optional ``lanes_count`` (logged as ``null``) are fitted on; a bad line
of any kind is skipped and counted (in the round's line, its decision and the state), never
fatal, never fitted on, and a restart goes on past it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from fakes import FakeAnthropic
from fakes.teacher import PromptTeacher
from oracle_service.distill import DistillationLog
from surrogate import distill, refit
from surrogate.distill_state import Workdir
from surrogate.distiller import Distiller
from surrogate.errors import DatasetUnreadable
from surrogate.teacher_log import read_labels
from tests.conftest import ROOT
from tests.distill_lines import BAD_LINES, BROKEN_OBSERVATION
from tests.surrogate.conftest import random_observation
from tests.surrogate.test_distill import ADMIN_KEY, append, argv, backend, heuristic_records


def write_bad(log: Path, *kinds: str) -> None:
    with log.open("ab") as f:
        for kind in kinds:
            f.write(BAD_LINES[kind] + b"\n")


def without_lanes_count(n: int, seed: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    bodies = []
    for _ in range(n):
        body = random_observation(rng)  # four lanes, the highway's default
        del body["lanes_count"]
        bodies.append(body)
    return bodies


@pytest.mark.integration
def test_the_distiller_fits_on_the_services_own_log_of_requests_without_lanes_count(
    oracle_server, tmp_path: Path, capsys
) -> None:
    """250 ``/recommend`` asks without ``lanes_count`` answered by ``claude`` (the wire-level
    fake, a teacher reading the prompt): the oracle logs them with ``"lanes_count": null``, and
    a distiller round fits on them and swaps the model in."""
    with FakeAnthropic(answer=PromptTeacher("careful")) as fake:
        server = oracle_server(
            ORACLE_CHAIN="cache,claude,heuristic", ORACLE_ADMIN_KEY=ADMIN_KEY,
            ANTHROPIC_API_KEY="sk-test", ANTHROPIC_BASE_URL=fake.url,
            ORACLE_CLAUDE_MODEL="claude-sonnet-5-5",
        )  # fmt: skip
        bodies = without_lanes_count(250, seed=27)
        with httpx.Client(base_url=server.url, timeout=60) as http, ThreadPoolExecutor(4) as pool:
            answers = list(pool.map(lambda b: http.post("/recommend", json=b).json(), bodies))
    answered = sum(a["source"] == "claude" for a in answers)
    assert answered >= 240  # (two scenes may round to one prompt: a cache hit)
    log = tmp_path / "cache" / DistillationLog.RELATIVE_PATH
    lines = log.read_bytes().splitlines()
    assert len(lines) == answered and all(b'"lanes_count":null' in line for line in lines)
    out = tmp_path / "distiller"
    assert distill.main(argv(server.url, log, out, "--every", "100")) == 0
    printed = capsys.readouterr().out
    (decision,) = Workdir(out).decisions()
    assert decision["decision"] == "swapped", printed
    assert decision["labels"] == answered and decision["bad_lines"] == 0
    assert "bad line" not in printed
    assert backend(server)["surrogate_path"] == decision["candidate"]
    # The oracle answers requests without lanes_count with it.
    fresh = without_lanes_count(16, seed=28)
    items = httpx.post(server.url + "/recommend/batch", json={"items": fresh}, timeout=30)
    assert {a["source"] for a in items.json()["items"]} == {"surrogate"}


def run_distiller(url: str, log: Path, out: Path) -> subprocess.CompletedProcess[str]:
    """One ``python -m surrogate.distill`` run, a process of its own (each run a restart)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ORACLE_")}
    return subprocess.run(
        [sys.executable, "-m", "surrogate.distill", *argv(url, log, out, "--every", "100")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


@pytest.mark.integration
def test_bad_lines_are_skipped_and_counted_and_a_restart_goes_on(oracle_server, tmp_path) -> None:
    """Every kind of bad line (invalid UTF-8, 200,000-deep nesting, not an object, fields
    missing or invalid, a valid action with a broken observation) among the teacher's labels:
    each run of the distiller (a restart) exits 0, fits on the valid labels only, and says how
    many lines it skipped in its round's line, its decision and its state, with one warning."""
    server = oracle_server(ORACLE_CHAIN="cache,heuristic", ORACLE_ADMIN_KEY=ADMIN_KEY)
    log, out = tmp_path / "llm-answers.jsonl", tmp_path / "distiller"
    append(log, heuristic_records(60, seed=21))
    write_bad(log, *BAD_LINES)
    append(log, heuristic_records(60, seed=22))
    kinds = len(BAD_LINES)
    first = run_distiller(server.url, log, out)
    assert first.returncode == 0, first.stderr[-3000:]
    assert (
        f"round 1: 120 labels, 120 new, holdout 24, {kinds} bad lines skipped; fit" in first.stdout
    ), first.stdout
    assert "-> swapped model-0001.skops" in first.stdout
    warnings = [line for line in first.stderr.splitlines() if "bad lines skipped" in line]
    assert len(warnings) == 1 and "(the line ending at byte " in warnings[0], first.stderr
    (decision,) = Workdir(out).decisions()
    assert decision["bad_lines"] == kinds and decision["log_end"] == log.stat().st_size
    assert Workdir(out).load_state().bad_lines == kinds
    # More bad lines and labels; a restart goes on past them all.
    write_bad(log, "invalid UTF-8", "nested 200,000 deep", BROKEN_OBSERVATION)
    append(log, heuristic_records(100, seed=23))
    second = run_distiller(server.url, log, out)
    assert second.returncode == 0, second.stderr[-3000:]
    assert f"round 2: 220 labels, 100 new, holdout 20, {kinds + 3} bad lines skipped; fit" in (
        second.stdout
    ), second.stdout
    assert Workdir(out).decisions()[-1]["decision"] in ("swapped", "kept"), second.stdout
    assert Workdir(out).load_state().bad_lines == kinds + 3


@pytest.mark.integration
def test_a_record_with_a_broken_observation_does_not_break_later_fits(
    oracle_server, tmp_path: Path, capsys
) -> None:
    """A record with a valid action but an observation the wire contract refuses is no label:
    the round fits and swaps, and so does the next one."""
    server = oracle_server(ORACLE_CHAIN="cache,heuristic", ORACLE_ADMIN_KEY=ADMIN_KEY)
    log, out = tmp_path / "llm-answers.jsonl", tmp_path / "distiller"
    append(log, heuristic_records(50, seed=31))
    write_bad(log, BROKEN_OBSERVATION)
    append(log, heuristic_records(70, seed=32))
    assert distill.main(argv(server.url, log, out, "--every", "100")) == 0
    assert "holdout 24, 1 bad line skipped; fit" in capsys.readouterr().out
    append(log, heuristic_records(100, seed=33))
    assert distill.main(argv(server.url, log, out, "--every", "100")) == 0
    decisions = Workdir(out).decisions()
    assert decisions[0]["decision"] == "swapped"
    assert decisions[1]["decision"] in ("swapped", "kept"), decisions[1]["reason"]
    assert [d["train_rows"] for d in decisions] == [96, 200]  # 120 - 24 held out; 220 - 20


def test_refit_skips_and_counts_bad_lines(tmp_path: Path, capsys) -> None:
    log = tmp_path / "llm-answers.jsonl"
    append(log, heuristic_records(20, seed=41))
    write_bad(log, BROKEN_OBSERVATION, "not an object", "invalid UTF-8")
    append(log, heuristic_records(10, seed=42))
    path = refit.write_rows(None, log, None, tmp_path / "m.skops")
    printed = capsys.readouterr().out
    assert "refit on 30 rows: 30 LLM answers from" in printed
    assert "; 3 bad lines skipped (the line ending at byte " in printed
    assert path.is_file()
    empty = tmp_path / "bad-only.jsonl"
    write_bad(empty, "a field missing")
    with pytest.raises(DatasetUnreadable, match="no highway rows; 1 bad line skipped"):
        refit.write_rows(None, empty, None, tmp_path / "n.skops")


def test_reads_go_past_trailing_bad_lines_and_count_them_once(tmp_path: Path) -> None:
    """The watcher's counts of new labels: bad lines at the end of the log are read past (the
    next read starts after them), so they are counted once and never block new labels."""
    log = tmp_path / "llm-answers.jsonl"
    append(log, heuristic_records(3, seed=51))
    write_bad(log, "invalid UTF-8", "a number")
    read = read_labels(log, None)
    assert len(read.labels) == 3 and read.skipped.count == 2
    assert read.end == log.stat().st_size  # past the bad lines
    assert read_labels(log, None, read.end).skipped.count == 0
    options = distill.parse_args(argv("http://oracle", log, tmp_path / "out", "--every", "5"))
    distiller = Distiller(options, client=None)  # type: ignore[arg-type]
    assert distiller.pending() == 3
    append(log, heuristic_records(2, seed=52))
    write_bad(log, "nested 200,000 deep")
    assert distiller.pending() == 5


def test_the_log_a_service_wrote_reads_back_record_for_record(tmp_path: Path) -> None:
    """What ``heuristic_records`` writes (this suite's stand-in for the oracle's lines) is the
    oracle's own record: every line reads back, none skipped."""
    log = tmp_path / "llm-answers.jsonl"
    records = heuristic_records(5, seed=61)
    append(log, records)
    read = read_labels(log, None)
    assert read.skipped.count == 0
    assert [json.loads(label.record.model_dump_json()) for label in read.labels] == records
