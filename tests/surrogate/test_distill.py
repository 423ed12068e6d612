"""The distiller (``python -m surrogate.distill``) against a real oracle on loopback: a round
swaps in a model that is not worse, keeps the serving one otherwise, never swaps a broken file;
watch mode refits as labels arrive, rides out an unreachable oracle, stops on SIGTERM and
resumes without refitting on the labels it used. The holdout rule and the not-worse rule are
also tested on their own."""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pandas as pd
import pytest

from docs_gen.commands import documents, shown_command_lines
from oracle_service.contract.schemas import Observation
from oracle_service.distill import LogRecord
from oracle_service.domain.heuristic import decide
from oracle_service.domain.scene import analyse
from surrogate import distill, refit
from surrogate.distill_options import DistillOptions
from surrogate.distill_state import State, Workdir
from surrogate.distiller import Distiller
from surrogate.holdout import Score, choose_holdout, judge, unseen_by
from surrogate.teacher_log import Label, read_labels
from tests.conftest import ROOT, OracleProcess, free_port
from tests.distill_lines import log_line
from tests.surrogate.conftest import random_observation, synthetic_frame

ADMIN_KEY = "admin-secret"
TEACHER = "claude:test"


def heuristic_records(n: int, seed: int, shift: int = 0) -> list[dict[str, Any]]:
    """``n`` log records of random scenes answered by the heuristic driver (a learnable
    teacher); ``shift`` answers the action ``shift`` places further instead (learnable too,
    but another teacher)."""
    rng = np.random.default_rng(seed)
    records = []
    for _ in range(n):
        body = random_observation(rng)
        action = (int(decide(analyse(Observation.model_validate(body))).action) + shift) % 5
        records.append(log_line(body, action, TEACHER))
    return records


def append(log: Path, records: list[dict[str, Any]]) -> None:
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a") as f:
        for record in records:
            f.write(json.dumps(record) + "\n")


def argv(server_url: str, log: Path, out: Path, *more: str) -> list[str]:
    return ["--oracle-url", server_url, "--admin-key", ADMIN_KEY, "--distill", str(log),
            "--out-dir", str(out), "--min-confidence", "0.0", *more]  # fmt: skip


def backend(server: OracleProcess) -> dict[str, Any]:
    return httpx.get(server.url + "/backend").json()


def model_files(out: Path) -> list[str]:
    return sorted(p.name for p in (out / "models").glob("*.skops"))


# -- the holdout and the rule, on their own -------------------------------------------------


def _labels(n: int, duplicate_of: dict[int, int] | None = None) -> list[Label]:
    """Labels ending at bytes 10, 20, ... logged at times 1, 2, ...; ``duplicate_of`` gives a
    label the observation of an earlier one."""
    same = duplicate_of or {}

    def body(i: int) -> dict[str, Any]:  # observation i: the leader 10 + i metres ahead
        return {"env": "highway", "kinematics": [[1, 100, 4, 25, 0], [1, 10 + i, 0, 0, 0]]}

    return [
        Label(10 * (i + 1), LogRecord.model_validate(
            log_line(body(same.get(i, i)), i % 5, ts=float(i + 1))))
        for i in range(n)
    ]  # fmt: skip


class _Model:
    path = "served.skops"


def test_the_holdout_is_the_newest_labels_unseen_by_the_serving_model() -> None:
    from surrogate.holdout import Served

    labels = _labels(10, duplicate_of={9: 7})  # the newest label repeats the 8th observation
    ours = Served(_Model(), trained_end=60, created=None)  # type: ignore[arg-type]
    pool = unseen_by(labels, ours, new_after=80)
    assert [label.end for label in pool] == [70, 80, 90, 100]  # after its training stopped
    # An observation its training rows hold is never held out; one label per observation.
    seen = {labels[6].key}  # (its dataset, say)
    holdout = choose_holdout(pool, 3, seen)
    assert [label.end for label in holdout] == [90, 100]  # 80 repeats 100's observation
    assert [label.end for label in choose_holdout(pool, 1, set())] == [100]
    # Someone else's model: only labels logged after its file was made.
    theirs = Served(_Model(), trained_end=None, created=7.5)  # type: ignore[arg-type]
    assert [label.ts for label in unseen_by(labels, theirs, new_after=0)] == [8.0, 9.0, 10.0]
    unknown = Served(_Model(), trained_end=None, created=None)  # type: ignore[arg-type]
    assert unseen_by(labels, unknown, new_after=0) == []  # of unknown age: no comparison
    assert [label.end for label in unseen_by(labels, None, new_after=80)] == [90, 100]
    with pytest.raises(ValueError, match="at least one label, got size 0"):
        choose_holdout(pool, 0, set())


def test_the_not_worse_rule() -> None:
    def at(accuracy: float) -> Score:
        return Score(accuracy=accuracy, threshold=0.9, coverage=1.0, covered_accuracy=accuracy)

    assert judge(at(0.80), at(0.80), floor=0.5).swap  # a tie swaps: not worse
    assert judge(at(0.81), at(0.80), floor=0.5).swap
    kept = judge(at(0.79), at(0.80), floor=0.5)
    assert not kept.swap and kept.reason == "worse: 0.790 < 0.800"
    assert judge(at(0.50), None, floor=0.5).swap  # nothing served: the majority floor
    assert not judge(at(0.49), None, floor=0.5).swap


def test_a_dataset_row_and_the_logs_record_of_one_request_are_one_observation(
    tmp_path: Path,
) -> None:
    """A warm-start dataset made by surrogate.dataset leaves the request's defaults out; the
    oracle logs the request as it read it (``"prompt": "full"`` filled in). They are one
    observation: the log's answer replaces the dataset's label, and a label whose observation
    the dataset holds is never held out (the candidate would have been fitted on it)."""
    frame = synthetic_frame(rows=40, seed=11)
    logged = [
        Observation.model_validate_json(o).model_dump(mode="json") for o in frame["observation"]
    ]
    assert "prompt" not in json.loads(frame["observation"][0]) and logged[0]["prompt"] == "full"
    assert refit.canonical(frame["observation"][0]) == refit.canonical(logged[0])
    assert refit.canonical(logged[0]) != refit.canonical(logged[1])
    # The log answers the dataset's first 30 observations, and 10 new ones.
    records = [log_line(body, (int(a) + 1) % 5, TEACHER, ts=1.0)
               for body, a in zip(logged[:30], frame["action"][:30], strict=True)]  # fmt: skip
    records += heuristic_records(10, seed=12)
    merged = refit.merge(frame, refit.label_rows(LogRecord.model_validate(r) for r in records))
    assert len(merged) == 40 - 30 + 40  # each answered observation once, with the log's label
    data, log = tmp_path / "warm.parquet", tmp_path / "llm-answers.jsonl"
    frame.to_parquet(data, index=False)
    append(log, records)
    options = DistillOptions(oracle_url="http://127.0.0.1:1", admin_key=ADMIN_KEY,
                            distill=log, out_dir=tmp_path / "out", data=data)  # fmt: skip
    distiller = Distiller(options, client=None)  # type: ignore[arg-type]
    labels = read_labels(log, None).labels
    holdout = choose_holdout(labels, 15, distiller._seen(labels, None))
    assert len(holdout) == 10 and [x.end for x in holdout] == [x.end for x in labels[30:]]
    # The dataset's rows of the held-out observations are left out of the training rows too.
    rows = distiller._training_rows(labels, labels[25:30])
    held = {refit.canonical(o) for o in logged[25:30]}
    assert len(rows) == 40 + 10 - 5 and not held & {refit.canonical(o) for o in rows["observation"]}


def test_labels_are_read_from_an_offset_and_a_torn_line_waits(tmp_path: Path) -> None:
    log = tmp_path / "llm-answers.jsonl"
    records = heuristic_records(3, seed=1)
    append(log, records[:2])
    with log.open("a") as f:
        f.write(json.dumps({**records[2], "model": "other"}) + "\n")
        f.write('{"torn": ')
    read = read_labels(log, TEACHER)
    labels = read.labels
    assert len(labels) == 2 and read.end == log.stat().st_size - len('{"torn": ')
    assert read.skipped.count == 0  # a torn last line is no bad line: it is not read yet
    assert len(read_labels(log, None).labels) == 3  # every model
    assert read_labels(log, TEACHER, start=labels[0].end).labels == labels[1:]


# -- the command line -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("more", "message"),
    [
        (["--every", "0"], "--every must be >= 1, got 0"),
        (["--every", "50", "--holdout", "50"], "--holdout must be at least 1 and below --every"),
        (["--min-confidence", "2"], "expected 'auto' or a number in [0, 1], got '2'"),
        (["--poll", "0"], "--poll must be > 0 seconds, got 0.0"),
    ],
)
def test_bad_options_exit_2_naming_the_value(more, message, capsys, tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        distill.parse_args(argv("http://x", tmp_path / "log", tmp_path / "out", *more))
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_required_options(monkeypatch, capsys) -> None:
    monkeypatch.delenv("ORACLE_ADMIN_KEY", raising=False)
    for args, message in [
        (["--out-dir", "o", "--cache-dir", "c"], "required: --oracle-url"),
        (["--oracle-url", "u", "--out-dir", "o"], "give the oracle's --cache-dir, or the log"),
        (["--oracle-url", "u", "--out-dir", "o", "--cache-dir", "c"], "--admin-key or $ORACLE"),
    ]:
        with pytest.raises(SystemExit):
            distill.parse_args(args)
        assert message in capsys.readouterr().err


def test_the_documented_commands_parse() -> None:
    found = [
        line
        for doc in documents()
        for line in shown_command_lines(doc.read_text())
        if line.module == "surrogate.distill" and not line.mention
    ]
    assert len(found) >= 2
    for line in found:
        options = distill.parse_args(line.words)
        assert options.out_dir is not None and options.oracle_url


def test_a_state_of_another_log_is_refused(tmp_path: Path, capsys) -> None:
    log = tmp_path / "llm-answers.jsonl"
    append(log, heuristic_records(3, seed=2))
    Workdir(tmp_path / "out").save_state(State(log_head="sha256:00", fitted_end=10))
    assert distill.main(argv("http://127.0.0.1:9", log, tmp_path / "out")) == 2
    assert "move that state file away" in capsys.readouterr().err


# -- rounds against a real oracle -------------------------------------------------------------


@pytest.mark.integration
def test_a_round_swaps_in_a_model_that_is_not_worse_and_a_rerun_does_not_refit(
    oracle_server, tmp_path: Path, capsys
) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic", ORACLE_ADMIN_KEY=ADMIN_KEY)
    log, out = tmp_path / "teacher" / "llm-answers.jsonl", tmp_path / "distiller"
    records = heuristic_records(250, seed=3)
    append(log, records)
    assert distill.main(argv(server.url, log, out, "--every", "200")) == 0
    printed = capsys.readouterr().out
    assert "round 1: 250 labels, 250 new, holdout 50; fit" in printed
    assert "-> swapped model-0001.skops" in printed
    served = out / "models" / "model-0001.skops"
    state = backend(server)
    assert state["surrogate_path"] == str(served.resolve())
    assert state["chain"] == ["cache", "surrogate", "heuristic"]  # the link was added
    assert state["surrogate_min_confidence"] == 0.0
    # The oracle answers new scenes with it.
    fresh = [r["observation"] for r in heuristic_records(16, seed=4)]
    answers = httpx.post(server.url + "/recommend/batch", json={"items": fresh}).json()["items"]
    assert {a["source"] for a in answers} == {"surrogate"}
    (decision,) = Workdir(out).decisions()
    assert decision["decision"] == "swapped" and decision["serving"] is None
    assert decision["candidate_score"]["accuracy"] >= decision["floor"] > 0
    # The 50 newest labels were held out of its training rows.
    rows = pd.read_parquet(refit.data_path_of(served))
    trained = {refit.canonical(o) for o in rows["observation"]}
    assert len(trained) == 200
    assert not trained & {refit.canonical(r["observation"]) for r in records[-50:]}
    # A rerun (a restart) finds no new label: no fit, no decision.
    assert distill.main(argv(server.url, log, out, "--every", "200")) == 0
    assert "0 new labels" in capsys.readouterr().out
    assert len(Workdir(out).decisions()) == 1 and model_files(out) == ["model-0001.skops"]


@pytest.mark.integration
def test_a_worse_candidate_is_kept_out_and_both_scores_are_logged(
    oracle_server, model_file: Path, tmp_path: Path, capsys
) -> None:
    # The oracle serves a model fitted on 1200 heuristic labels (made before any label below).
    server = oracle_server(ORACLE_CHAIN="cache,surrogate,heuristic", ORACLE_ADMIN_KEY=ADMIN_KEY,
                           ORACLE_SURROGATE_PATH=str(model_file))  # fmt: skip
    log, out = tmp_path / "llm-answers.jsonl", tmp_path / "distiller"
    # The older labels teach another mapping than the newest, the heuristic's, held out.
    append(log, heuristic_records(160, seed=5, shift=1) + heuristic_records(40, seed=6))
    assert distill.main(argv(server.url, log, out, "--every", "200", "--holdout", "40")) == 0
    (decision,) = Workdir(out).decisions()
    assert decision["decision"] == "kept"
    candidate, serving = decision["candidate_score"], decision["serving_score"]
    assert candidate["accuracy"] < serving["accuracy"]
    assert decision["reason"] == f"worse: {candidate['accuracy']:.3f} < {serving['accuracy']:.3f}"
    assert decision["serving"] == str(model_file) and decision["holdout"] == 40
    assert f"vs serving {serving['accuracy']:.3f} (model.skops) -> kept" in capsys.readouterr().out
    assert backend(server)["surrogate_path"] == str(model_file)  # not swapped
    assert model_files(out) == []  # the candidate is not kept


@pytest.mark.integration
@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_a_broken_candidate_is_never_swapped(
    damage: str, oracle_server, tmp_path: Path, monkeypatch, capsys
) -> None:
    real_fit = refit.fit_model

    def broken_fit(data_path: Path, out: Path, **kwargs: Any) -> int:
        if damage == "garbage":
            out.write_bytes(b"not a model at all")
            return 0
        code = real_fit(data_path, out, **kwargs)
        out.write_bytes(out.read_bytes()[: out.stat().st_size // 2])
        return code

    monkeypatch.setattr(refit, "fit_model", broken_fit)
    server = oracle_server(ORACLE_CHAIN="cache,heuristic", ORACLE_ADMIN_KEY=ADMIN_KEY)
    log, out = tmp_path / "llm-answers.jsonl", tmp_path / "distiller"
    append(log, heuristic_records(120, seed=7))
    assert distill.main(argv(server.url, log, out, "--every", "100")) == 0
    (decision,) = Workdir(out).decisions()
    assert decision["decision"] == "refused" and decision["candidate_score"] is None
    assert "the candidate fails to load or to predict" in decision["reason"]
    assert "-> refused: the candidate fails to load" in capsys.readouterr().out
    state = backend(server)
    assert state["surrogate_path"] is None and state["chain"] == ["cache", "heuristic"]
    assert model_files(out) == []


@pytest.mark.integration
def test_a_spent_budget_runs_a_round_on_fewer_labels_than_every(
    oracle_server, tmp_path: Path, capsys
) -> None:
    """With the budget spent no label comes until it is raised: the labels that wait are used
    (at least a fifth of --every), not left unused; with budget left they wait for --every."""
    server = oracle_server(ORACLE_CHAIN="cache,heuristic", ORACLE_ADMIN_KEY=ADMIN_KEY)
    log, out = tmp_path / "llm-answers.jsonl", tmp_path / "distiller"
    append(log, heuristic_records(15, seed=12))
    every = ["--every", "100"]
    assert distill.main(argv(server.url, log, out, *every)) == 0  # unlimited budget: waits
    assert "15 new labels" in capsys.readouterr().out and Workdir(out).decisions() == []
    put = httpx.put(server.url + "/budget", json={"limit_calls": 0},
                    headers={"X-Admin-Key": ADMIN_KEY})  # fmt: skip
    assert put.status_code == 200 and put.json()["remaining_calls"] == 0
    assert distill.main(argv(server.url, log, out, *every)) == 0  # spent, but 15 < 100 // 5
    assert "15 new labels" in capsys.readouterr().out and Workdir(out).decisions() == []
    append(log, heuristic_records(15, seed=13))
    assert distill.main(argv(server.url, log, out, *every, "--no-round-when-spent")) == 0
    assert "30 new labels" in capsys.readouterr().out and Workdir(out).decisions() == []
    assert distill.main(argv(server.url, log, out, *every)) == 0
    assert "round 1: 30 labels, 30 new, holdout 6 (the budget is spent)" in capsys.readouterr().out
    (decision,) = Workdir(out).decisions()
    assert decision["trigger"] == "spent" and decision["decision"] == "swapped"
    assert backend(server)["surrogate_path"] == decision["candidate"]


@pytest.mark.parametrize(
    ("view", "refused_before", "spent"),
    [
        ({"remaining_calls": 0, "reserved_calls": 0, "remaining_usd": None}, None, True),
        ({"remaining_calls": None, "reserved_calls": 0, "remaining_usd": 0.0}, None, True),
        (
            {
                "remaining_calls": 5,
                "reserved_calls": 0,
                "remaining_usd": None,
                "queue": {"held_for_budget": True, "in_flight": 0},
            },
            None,
            True,
        ),
        ({"remaining_calls": 0, "reserved_calls": 1, "remaining_usd": None}, None, False),
        (
            {
                "remaining_calls": 0,
                "reserved_calls": 0,
                "remaining_usd": None,
                "queue": {"held_for_budget": True, "in_flight": 2},
            },
            None,
            False,
        ),
        ({"remaining_calls": 3, "reserved_calls": 0, "remaining_usd": 1.0}, None, False),
        ({"remaining_calls": None, "reserved_calls": 0, "remaining_usd": None}, None, False),
        # A dollar budget with less left than a call's worst case refuses calls: it is spent
        # once the ledger refused one since the last look, not before.
        ({"remaining_usd": 0.004, "reserved_calls": 0, "refused": 3}, 1, True),
        ({"remaining_usd": 0.004, "reserved_calls": 0, "refused": 3}, 3, False),
        ({"remaining_usd": 0.004, "reserved_calls": 0, "refused": 3}, None, False),
        ({"remaining_usd": 0.004, "reserved_calls": 1, "refused": 3}, 1, False),
    ],
)
def test_a_budget_is_spent_only_with_nothing_left_and_nothing_in_flight(
    view, refused_before, spent
) -> None:
    from surrogate.distiller import budget_spent

    assert budget_spent(view, refused_before) is spent


@pytest.mark.parametrize("status", [503, 404])
def test_a_budget_that_cannot_be_read_is_not_spent_and_the_labels_wait(
    status: int, tmp_path: Path
) -> None:
    """An oracle without a ledger (503) or without GET /budget (404): no round on fewer than
    --every labels, the watcher goes on; with a dollar budget, refusals since the last look
    make it spent."""
    from trainer.client import OracleClient

    views: list[httpx.Response] = [httpx.Response(status, json={"detail": "no ledger"})]
    chain = {"chain": ["cache", "heuristic"], "surrogate_min_confidence": 0.9,
             "surrogate_path": None, "links": {"surrogate": {"available": False}}}  # fmt: skip

    def oracle(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/budget":
            return views.pop(0)
        if request.method == "GET":
            return httpx.Response(200, json=chain)
        return httpx.Response(200, json={**chain, **json.loads(request.content)})

    log, out = tmp_path / "llm-answers.jsonl", tmp_path / "distiller"
    append(log, heuristic_records(40, seed=14))
    options = distill.parse_args(argv("http://oracle", log, out, "--every", "100"))
    http = httpx.Client(base_url="http://oracle", transport=httpx.MockTransport(oracle))
    distiller = Distiller(options, OracleClient(client=http, backoff=0.01, retries=0))
    assert distiller.round() is None and not views  # asked, failed, not spent
    dollars = {"remaining_usd": 0.01, "remaining_calls": None, "reserved_calls": 0}
    views += [httpx.Response(200, json={**dollars, "refused": 2}),
              httpx.Response(200, json={**dollars, "refused": 5})]  # fmt: skip
    assert distiller.round() is None  # the first look: no earlier count to compare with
    decision = distiller.round()  # refused since: spent
    assert decision is not None and decision["trigger"] == "spent" and decision["new"] == 40


class _Lines:
    """The output lines of a process, read in a thread, waited for by pattern."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.seen: list[str] = []
        self._queue: queue.Queue[str] = queue.Queue()
        assert proc.stdout is not None
        stream = proc.stdout
        threading.Thread(target=lambda: [self._queue.put(x) for x in stream], daemon=True).start()

    def wait_for(self, pattern: str, timeout: float = 90.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self._queue.get(timeout=0.5)
            except queue.Empty:
                continue
            self.seen.append(line)
            if re.search(pattern, line):
                return line
        raise AssertionError(f"no line matching {pattern!r} in:\n{''.join(self.seen)}")


@pytest.mark.slow  # the distiller and an oracle process
@pytest.mark.integration
def test_watch_refits_as_labels_arrive_survives_the_oracle_away_and_stops_on_sigterm(
    tmp_path: Path, capsys
) -> None:
    log, out = tmp_path / "llm-answers.jsonl", tmp_path / "distiller"
    append(log, heuristic_records(120, seed=8))
    env = {"ORACLE_CHAIN": "cache,heuristic", "ORACLE_ADMIN_KEY": ADMIN_KEY,
           "ORACLE_CACHE_DIR": str(tmp_path / "cache")}  # fmt: skip
    # Not started yet, and its URL already given: a port of its own, kept (not moved).
    server = OracleProcess(env, tmp_path / "oracle.log", port=free_port())
    command = [sys.executable, "-m", "surrogate.distill", "--watch", "--poll", "0.2",
               *argv(server.url, log, out, "--every", "100")]  # fmt: skip
    child_env = {k: v for k, v in os.environ.items() if not k.startswith("ORACLE_")}
    child_env["PYTHONUNBUFFERED"] = "1"
    proc = subprocess.Popen(
        command,
        cwd=ROOT,
        env=child_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines = _Lines(proc)
    try:
        lines.wait_for(r"^oracle unreachable, retrying every 0\.2 s")
        server.start()
        lines.wait_for(r"^round 1: 120 labels, 120 new, holdout 24; .* -> swapped model-0001")
        lines.wait_for(r"^oracle reachable again")
        append(log, heuristic_records(60, seed=9))
        time.sleep(1.0)  # fewer than --every: no round yet
        append(log, heuristic_records(40, seed=10))
        second = lines.wait_for(r"^round 2: 220 labels, 100 new, holdout 20; ")
        assert re.search(r"vs serving [0-9.]+ \(model-0001\.skops\) -> (swapped model-0002|kept)",
                         second), second  # fmt: skip
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        lines.wait_for(r"^stopped; state in ")
        assert sum(line.startswith("round ") for line in lines.seen) == 2
        decisions = Workdir(out).decisions()
        assert [d["round"] for d in decisions] == [1, 2]
        # Round 2 held out only labels logged after model-0001's training rows ended.
        assert decisions[1]["holdout_ends"][0] > decisions[0]["log_end"]
        assert "model-0001.skops" in model_files(out)  # a served file stays
        assert Path(backend(server)["surrogate_path"]).name in model_files(out)
        # Restarted, it resumes where it stopped: no round on the labels it used.
        assert distill.main(argv(server.url, log, out, "--every", "100")) == 0
        assert "0 new labels" in capsys.readouterr().out
        assert len(Workdir(out).decisions()) == 2
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        server.stop()


def test_a_swap_that_cannot_reach_the_oracle_leaves_the_labels_new(tmp_path: Path) -> None:
    """The oracle gone at the swap: the decision says so, the candidate goes, and the next
    round refits on the same labels (and swaps, the oracle being back)."""
    from surrogate.distiller import Distiller
    from trainer.client import OracleClient

    puts: list[dict[str, Any]] = []
    chain = {"chain": ["cache", "heuristic"], "surrogate_min_confidence": 0.9,
             "surrogate_path": None, "links": {"surrogate": {"available": False}}}  # fmt: skip

    def oracle(request: httpx.Request) -> httpx.Response:
        if request.method == "GET":
            return httpx.Response(200, json=chain)
        puts.append(json.loads(request.content))
        if len(puts) <= 3:  # the first PUT and its two retries
            return httpx.Response(503, json={"detail": "restarting"})
        return httpx.Response(200, json={**chain, **puts[-1]})

    log, out = tmp_path / "llm-answers.jsonl", tmp_path / "distiller"
    append(log, heuristic_records(120, seed=11))
    options = distill.parse_args(argv("http://oracle", log, out, "--every", "100"))
    http = httpx.Client(base_url="http://oracle", transport=httpx.MockTransport(oracle))
    distiller = Distiller(options, OracleClient(client=http, backoff=0.01))
    first = distiller.round()
    assert first is not None and first["decision"] == "unreachable"
    assert "could not be reached for the swap" in first["reason"]
    assert model_files(out) == [] and Workdir(out).load_state().fitted_end == 0
    second = distiller.round()  # the same 120 labels are still new
    assert second is not None and second["new"] == 120 and second["decision"] == "swapped"
    assert puts[-1]["chain"] == ["cache", "surrogate", "heuristic"]
    assert puts[-1]["surrogate_min_confidence"] == 0.0
    assert puts[-1]["surrogate_path"] == second["candidate"]
    assert model_files(out) == ["model-0002.skops"]  # model-0001 was never served: gone
    assert Workdir(out).load_state().fitted_end == log.stat().st_size
