"""``benchmarks.local_llm`` and ``benchmarks.prompt_variants``: the record files, how the
oracle's link read each answer, the figures, and a resumed run, on the prompt-reading fakes
behind a fake llama-cpp-python server (in this process); the driving through real oracles and
the local model itself are the slow tests at the end."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from benchmarks._record import Record
from benchmarks.local_llm import __main__ as bench
from benchmarks.local_llm import driving
from benchmarks.local_llm.answers import FIELDS, HEURISTIC, Endpoint, Job, answers, run_endpoint
from benchmarks.local_llm.figures import answer_figures, driving_figures
from benchmarks.prompt_teacher.diagnose import heuristic_action
from benchmarks.prompt_teacher.states import DEFAULT_OUT, read
from benchmarks.prompt_variants import variant_figures
from fakes import FakeOpenAI
from fakes.teacher import PromptTeacher
from oracle_service.links.llm import LLMOptions
from oracle_service.metrics import Metrics

STATES = read(DEFAULT_OUT)[:8]
OPTIONS = LLMOptions(max_tokens=300, timeout=10.0, retries=0)


@pytest.fixture
def careful() -> Iterator[tuple[FakeOpenAI, Endpoint]]:
    with FakeOpenAI(
        answer=PromptTeacher("careful"), server="llama-cpp-python", require_key=False
    ) as fake:
        yield fake, Endpoint("careful", fake.base_url, "fake-careful")


def _quiet(_: str) -> None:
    pass


def test_answers_are_read_as_the_oracles_link_reads_them(tmp_path: Path, careful) -> None:
    fake, endpoint = careful
    record = Record(tmp_path / "answers.jsonl", FIELDS)
    structured = Job("fixture", STATES, "careful", "json_object")
    assert run_endpoint(structured, endpoint, record, _quiet, options=OPTIONS) == len(STATES)
    items = list(answers(record, structured))
    assert [i["how"] for i in items] == ["structured"] * len(STATES)
    assert [i["action"] for i in items] == [heuristic_action(dict(b)) for b in STATES]
    assert all(len(i["seconds"]) == 1 and i["seconds"][0] > 0 for i in items)
    assert all(r["response_format"]["type"] == "json_object" for r in fake.requests)

    teacher = PromptTeacher("careful")
    # The reminder turn's last message is the reminder, which the prompt teacher cannot read.
    fake.answer = lambda system, user: (
        "Final decision: IDLE"
        if user.startswith("Your answer did not end")
        else teacher(system, user)
    )
    free = Job("fixture", STATES, "careful", "off")
    fake.faults = ["garbage", "ok", "garbage", "garbage", "500"]
    run_endpoint(free, endpoint, record, _quiet, options=OPTIONS, indices=range(4))
    got = {i["index"]: i for i in answers(record, free)}
    assert got[0]["how"] == "reminder" and len(got[0]["seconds"]) == 2  # garbage, then read
    assert got[0]["action"] == "IDLE"
    assert got[1]["how"] == "unparsable" and got[1]["action"] is None  # garbage twice
    assert got[2]["how"] == "error:error" and got[2]["action"] is None  # a 500, no retry
    assert got[3]["how"] == "decision" and got[3]["action"] == heuristic_action(dict(STATES[3]))
    assert "response_format" not in fake.requests[-1]


def test_a_rerun_asks_only_the_states_not_recorded(tmp_path: Path, careful) -> None:
    fake, endpoint = careful
    path = tmp_path / "answers.jsonl"
    job = Job("fixture", STATES, "careful", "json_object", "minimal")
    run_endpoint(job, endpoint, Record(path, FIELDS), _quiet, options=OPTIONS, indices=range(3))
    assert fake.calls == 3
    record = Record(path, FIELDS)
    assert run_endpoint(job, endpoint, record, _quiet, options=OPTIONS) == len(STATES) - 3
    assert fake.calls == len(STATES)
    assert [i["index"] for i in answers(record, job)] == list(range(len(STATES)))
    past = time.monotonic() - 1.0
    other = Job("fixture", STATES, "careful", "off")
    assert run_endpoint(other, endpoint, record, _quiet, options=OPTIONS, deadline=past) == 0
    with pytest.raises(ValueError, match="not in set 'fixture' of 8"):
        run_endpoint(job, endpoint, record, _quiet, options=OPTIONS, indices=[8])


def test_the_figures_count_an_unread_answer_as_a_disagreement() -> None:
    items: list[dict[str, Any]] = [
        {"index": 0, "action": "IDLE", "how": "structured", "seconds": [0.1]},
        {"index": 1, "action": "SLOWER", "how": "reminder", "seconds": [0.2, 0.4]},
        {"index": 2, "action": None, "how": "unparsable", "seconds": [0.3, 0.3]},
        {"index": 3, "action": "FASTER", "how": "decision", "seconds": [1.0]},
    ]
    figures = answer_figures(items, {0: "IDLE", 1: "SLOWER", 2: "IDLE", 3: "IDLE"})
    assert figures["answered"] == 4 and figures["latency"]["calls"] == 6
    assert figures["latency"]["p50_s"] == pytest.approx(0.3)
    assert figures["parsed"]["point"] == 0.75 and figures["parsed_first_answer"]["point"] == 0.5
    assert figures["agreement_with_heuristic"]["point"] == 0.5
    assert figures["distribution"] == {"LANE_LEFT": 0, "IDLE": 1, "LANE_RIGHT": 0, "FASTER": 1,
                                       "SLOWER": 1, "none": 1}  # fmt: skip
    with pytest.raises(ValueError, match="no heuristic answer for states \\[3\\]"):
        answer_figures(items, {0: "IDLE", 1: "SLOWER", 2: "IDLE"})


def test_the_driving_figures_weigh_speed_by_decisions_and_changes_by_minutes() -> None:
    episodes = [
        {"seed": 0, "crashed": False, "mean_speed": 20.0, "decisions": 30, "lane_changes": 2,
         "driving_s": 30.0},
        {"seed": 1, "crashed": True, "mean_speed": 10.0, "decisions": 10, "lane_changes": 0,
         "driving_s": 10.0},
    ]  # fmt: skip
    figures = driving_figures(episodes, driving.Counter({"openai": 38, "heuristic (fallback)": 2}))
    assert figures["success"]["point"] == 0.5 and figures["crashed_seeds"] == [1]
    assert figures["mean_speed"]["point"] == pytest.approx((20 * 30 + 10 * 10) / 40)
    assert figures["lane_changes_per_min"]["point"] == pytest.approx(2 / (40 / 60))
    assert figures["fallback_share"] == 0.05


def test_the_variants_are_compared_on_the_states_all_answered() -> None:
    by_variant: dict[str, dict[int, str | None]] = {
        "full": {0: "IDLE", 1: "SLOWER", 2: "FASTER", 3: "IDLE"},
        "minimal": {0: "IDLE", 1: "IDLE", 2: None, 3: "IDLE"},
        "no_verification": {0: "IDLE", 1: "SLOWER", 2: "FASTER"},  # state 3 not yet asked
    }
    figures = variant_figures(by_variant, {0: "IDLE", 1: "SLOWER", 2: "FASTER", 3: "IDLE"})
    assert figures["states"] == 3
    full = figures["variants"]["full"]
    assert full["distribution"]["IDLE"]["point"] == pytest.approx(1 / 3, abs=1e-4)
    assert figures["variants"]["minimal"]["distribution"]["none"]["point"] == pytest.approx(
        1 / 3, abs=1e-4
    )
    assert figures["variants"]["minimal"]["read"]["point"] == pytest.approx(2 / 3, abs=1e-4)
    pairs = {(p["a"], p["b"]): p for p in figures["pairs"]}
    assert pairs[("full", "minimal")]["states"] == 2  # state 2: minimal's answer not read
    assert pairs[("full", "minimal")]["agreement"]["point"] == 0.5
    assert pairs[("full", "no_verification")]["agreement"]["point"] == 1.0


def test_answer_counts_read_the_oracles_metrics() -> None:
    metrics = Metrics()
    metrics.answered_many("openai", False, 0.2, 5)
    metrics.answered_many("heuristic", True, 0.001, 2)
    counts = driving.answer_counts(metrics.render().decode())
    assert counts == {"openai": 5, "heuristic (fallback)": 2}
    assert driving.chunks([7, 3, 4, 5, 6, 9], 3) == [[3, 4, 5], [6, 7], [9]]


def test_the_benchmark_on_the_fakes_resumes_and_reports(tmp_path: Path, monkeypatch) -> None:
    saved: list[dict] = []
    monkeypatch.setattr(bench, "publish", lambda name, result, *_: saved.append(result))
    argv = ["--teachers", "careful,assertive", "--sets", "fixture", "--first", "6",
            "--free-states", "2", "--episodes", "0", "--workdir", str(tmp_path)]  # fmt: skip
    assert bench.main(argv) == 0
    lines = (tmp_path / "answers.jsonl").read_text().splitlines()
    assert len(lines) == 6 + 2 * (6 + 2)  # the heuristic, then each fake in both modes
    assert bench.main(argv) == 0  # nothing left to ask
    assert (tmp_path / "answers.jsonl").read_text().splitlines() == lines
    by = {(a["teacher"], a["mode"]): a for a in saved[-1]["answers"]}
    assert by[("careful", "off")]["answered"] == 2 and by[("careful", "off")]["asked"] == 2
    assert by[("careful", "json_object")]["parsed"]["point"] == 1.0
    assert by[(HEURISTIC, "-")]["answered"] == 6
    assert saved[-1]["driving"] == [] and "first 6" in saved[-1]["state_sets"]["fixture"]
    with pytest.raises(SystemExit):
        bench.parse_args([*argv, "--teachers", "claude"])  # not a teacher of the benchmark


@pytest.mark.slow
def test_driving_records_its_chunks_and_a_rerun_drives_nothing(tmp_path: Path, careful) -> None:
    fake, endpoint = careful
    record = Record(tmp_path / "driving.jsonl", driving.FIELDS)
    servers = {"careful": endpoint}
    assert driving.drive("careful", ["train"], [0], servers, record, _quiet, chunk=1) == 1
    (item,) = record.items.values()
    assert item["setting"] == "train" and item["mode"] == "json_object"
    (episode,) = item["episodes"]
    assert episode["seed"] == 0 and episode["policy"] == "llm"
    assert item["sources"] == {"openai": episode["decisions"]}  # every decision the fake's
    assert fake.calls == episode["decisions"]
    again = Record(tmp_path / "driving.jsonl", driving.FIELDS)
    assert driving.drive("careful", ["train"], [0], servers, again, _quiet) == 0
    assert fake.calls == episode["decisions"]  # no oracle started, nothing asked
    costs = driving.costs_of(again, "train", "careful")
    assert costs["decisions"] == episode["decisions"] and costs["driver_cpu_s"] > 0
    assert "server_cpu_s" not in costs  # the fake is no process of ours


def test_the_summary_rows_set_the_local_model_beside_the_fakes_and_the_heuristic() -> None:
    from benchmarks.summary_local_llm import local_llm, prompt_variants

    def answered(teacher: str, mode: str, agree: float, p50: float) -> dict[str, Any]:
        share = {"point": agree, "low": agree - 0.05, "high": agree + 0.05}
        return {"states": "training", "teacher": teacher, "mode": mode, "answered": 600,
                "latency": {"calls": 600, "p50_s": p50, "p99_s": 2 * p50},
                "parsed": {"point": 1.0, "low": 1.0, "high": 1.0},
                "agreement_with_heuristic": share}  # fmt: skip

    episode = {"seed": 0, "crashed": False, "mean_speed": 20.0, "decisions": 30,
               "lane_changes": 1, "driving_s": 30.0}  # fmt: skip
    result = {
        "answers": [answered("local", "json_object", 0.4, 0.35), answered("local", "off", 0.1, 3.0),
                    answered("careful", "json_object", 0.99, 0.08)],
        "driving": [
            {"setting": "dilu", "driver": d, **driving_figures([episode], driving.Counter())}
            for d in ("heuristic", "local")
        ],
    }  # fmt: skip
    rows = {r.figure: r for r in local_llm(result)}
    lat = rows["local model per call, `training` states, json_object (p50 / p99)"]
    assert lat.measured.startswith("350 ms / 700 ms") and "careful fake" in lat.baseline
    agree = rows["local model = heuristic, `training` states (600), json_object"]
    assert agree.measured == "40.0% [35.0%, 45.0%]" and "careful fake: 99.0%" in agree.baseline
    drive = rows["local model driving `dilu` via the oracle (success, speed; 1 episodes)"]
    assert drive.measured.startswith("100% [100%, 100%] at 20.0") and "heuristic" in drive.baseline
    pairs = {"a": "full", "b": "minimal", "states": 1000,
             "agreement": {"point": 0.7, "low": 0.67, "high": 0.73}}  # fmt: skip
    (row,) = prompt_variants({"teacher": "local", "mode": "json_object",
                              "figures": {"states": 1000, "pairs": [pairs]}})  # fmt: skip
    assert row.measured == "full vs minimal 70.0% [67.0%, 73.0%]" and "1,000 states" in row.figure


def test_the_servers_cpu_is_recorded_per_answer_when_its_clock_is_known(tmp_path, careful):
    _, endpoint = careful
    ticks = iter([0.0, 0.25, 1.0, 1.5])  # the server's CPU seconds, read before and after a call
    clocked = Endpoint("careful", endpoint.base_url, endpoint.model, cpu_seconds=ticks.__next__)
    record = Record(tmp_path / "answers.jsonl", FIELDS)
    job = Job("fixture", STATES, "careful", "json_object")
    run_endpoint(job, clocked, record, _quiet, options=OPTIONS, indices=range(2))
    items = list(answers(record, job))
    assert [i["server_cpu_s"] for i in items] == [0.25, 0.5]
    assert answer_figures(items, {0: "x", 1: "y"})["latency"]["server_cpu_s_per_answer"] == 0.375


@pytest.mark.slow
@pytest.mark.xdist_group("local-llm")
def test_the_local_model_answers_the_benchmarks_states_constrained(tmp_path, local_llm) -> None:
    """The real SmolLM2-135M, held to the five names: every answer read as the JSON one."""
    endpoint = Endpoint("local", local_llm.base_url, local_llm.model_name,
                        cpu_seconds=local_llm.cpu_seconds)  # fmt: skip
    record = Record(tmp_path / "answers.jsonl", FIELDS)
    job = Job("fixture", STATES, "local", "json_object", "minimal")
    options = LLMOptions(max_tokens=300, timeout=60.0, retries=0)
    assert run_endpoint(job, endpoint, record, _quiet, options=options, indices=range(3)) == 3
    items = list(answers(record, job))
    assert [i["how"] for i in items] == ["structured"] * 3
    assert all(i["server_cpu_s"] > 0 and len(i["seconds"]) == 1 for i in items)
