"""``benchmarks.summary``: result files → the table in BENCHMARKS.md (not the figures themselves,
which only the benchmarks measure)."""

from __future__ import annotations

import json
import re
from pathlib import Path

from benchmarks import summary

META = {"date": "2026-12-15 03:00 UTC", "machine": "Test CPU, 2 cores, x86_64",
        "command": "python -m benchmarks.x --y 1"}  # fmt: skip


def result(directory: Path, name: str, **report: object) -> None:
    directory.mkdir(exist_ok=True)
    (directory / f"{name}.json").write_text(json.dumps({**report, "_meta": META}))


def test_rows_judge_each_figure_against_its_target(tmp_path: Path) -> None:
    res = tmp_path / "results"
    result(res, "recommend_throughput", req_per_s={"oracle": 7000, "trivial": 10000},
           ratio_vs_trivial=0.7, startup_process_to_ready_s=2.5)  # fmt: skip
    result(res, "training_throughput-1env", shaped_over_unshaped_1env=0.96,
           steps_per_s={"unshaped, 1 env": 40.0})  # fmt: skip
    result(res, "heuristic_driver-highway-0", seed0=0, episodes=50, results=[
        {"env": "highway", "policy": "heuristic", "success_rate": 1.0, "mean_speed": 18.1},
        {"env": "highway", "policy": "keep-distance", "success_rate": 0.9, "mean_speed": 17.0},
    ])  # fmt: skip
    older = {**META, "date": "2026-12-14 03:00 UTC"}
    (res / "training_throughput.json").write_text(json.dumps({
        "shaped_over_unshaped_1env": 0.5, "two_envs_over_one_unshaped": 1.7,
        "steps_per_s": {"unshaped, 1 env": 30.0}, "_meta": older}))  # fmt: skip
    found, metas = summary.rows(res)
    by = {r.figure.split(" (")[0]: r for r in found}
    assert by["`/recommend` from the cache vs a trivial FastAPI endpoint"].met is True  # 0.70
    assert by["oracle start-up, process start to `/ready` 200"].met is False  # 2.5 s
    shaped = by["DQN env steps/s, shaped ÷ unshaped, 1 env"]
    # Each training figure from the newest run that measured it.
    assert shaped.met is True and shaped.source == "training_throughput-1env"
    two = by["DQN env steps/s, `--n-envs 2` ÷ 1"]
    assert two.source == "training_throughput" and two.met is True
    highway = by["heuristic driver, highway, seeds 0..49"]
    assert highway.measured == "100% at 18.1 m/s" and highway.met is False
    assert "keep-distance: 90%" in highway.baseline
    # What was not run says so instead of vanishing.
    assert by["`surrogate_throughput`"].measured == "not run yet"
    assert metas["recommend_throughput"] == META


def test_write_replaces_only_its_block(tmp_path: Path) -> None:
    res = tmp_path / "results"
    result(res, "surrogate_throughput", batch=256, obs_per_s={"surrogate": 9000,
           "heuristic": 6000}, surrogate_vs_heuristic=1.5)  # fmt: skip
    md = tmp_path / "BENCHMARKS.md"
    md.write_text("# Benchmarks\n\n## Details\n\nhand-written text\n")
    first = summary.write(md, res)
    assert first.startswith("# Benchmarks\n") and first.count(summary.BEGIN) == 1
    assert "| 9,000 |" in first and "**no**" in first and "hand-written text" in first
    assert META["command"] in first
    result(res, "surrogate_throughput", batch=256, obs_per_s={"surrogate": 12000,
           "heuristic": 6000}, surrogate_vs_heuristic=2.0)  # fmt: skip
    second = summary.write(md, res)
    assert second.count(summary.BEGIN) == 1
    assert "| 12,000 |" in second and "| 9,000 |" not in second
    assert second.endswith("## Details\n\nhand-written text\n")


def test_an_old_result_file_is_named_in_the_error(tmp_path: Path, capsys) -> None:
    res = tmp_path / "results"
    result(res, "llm_budget", requests=10)
    assert summary.main(["--results", str(res), "--out", str(tmp_path / "B.md")]) == 2
    assert "llm_budget.json lacks" in capsys.readouterr().err


def test_the_async_teachers_agreement_is_judged_with_its_baselines(tmp_path: Path) -> None:
    res = tmp_path / "results"
    result(res, "async_teacher", main={"steps": 100_000, "agreement": 0.931}, llm_calls=1000,
           baseline_free_labels={"labels": 3000, "agreement": 0.802},
           baseline_no_distiller={"agreement": 0.874}, total_wall_s=5400.0)  # fmt: skip
    found, _ = summary.rows(res)
    agreement, wall = [r for r in found if r.source == "async_teacher"]
    assert agreement.figure.startswith("agreement with the prompt-reading teacher on all 100,000")
    # No --pace: the even pace; no trigger in the distiller's decisions: rounds every 100 labels.
    assert agreement.figure.endswith(
        "1,000 LLM calls spread over the whole run, a round every 100 labels"
    )
    assert (agreement.measured, agreement.met) == ("0.931", False)  # under 0.95
    assert agreement.baseline == (
        "free heuristic labels (3,000): 0.802; no distiller (replayed): 0.874"
    )
    assert wall.measured == "5,400 s (1.5 h)" and wall.met is None
    result(
        res,
        "async_teacher",
        main={"steps": 100_000, "agreement": 0.951},
        llm_calls=1000,
        args={"pace": "0.25", "distill_every": "50"},
        baseline_free_labels={"labels": 3000, "agreement": 0.802},
        total_wall_s=5400.0,
        distiller={"rounds": 3, "last": {"round": 3, "trigger": "spent"}},
    )
    (met,) = [r for r in summary.rows(res)[0] if r.source == "async_teacher" and r.target]
    assert met.met is True and "no distiller" not in met.baseline  # --no-replay: left out
    assert met.figure.endswith(
        "1,000 LLM calls spread over its first 25%, a round every 50 labels or on a spent budget"
    )


def test_the_what_if_row_names_the_best_scenario_and_the_fewest_calls_that_meet_the_target(
    tmp_path: Path,
) -> None:
    res = tmp_path / "results"
    scenarios = [
        {"name": "as run", "agreement": 0.912, "calls": 1000},
        {"name": "3000 calls", "agreement": 0.953, "calls": 3000},
        {"name": "5000 calls", "agreement": 0.961, "calls": 5000},
    ]
    result(res, "async_teacher_what_if", steps=100_000, measured_agreement=0.909,
           scenarios=scenarios)  # fmt: skip
    (row,) = [r for r in summary.rows(res)[0] if r.source == "async_teacher_what_if"]
    assert row.measured == "0.912 / 0.961 (5000 calls, 5,000 calls)"
    assert row.baseline == "measured: 0.909; fewest calls that meet 0.95: 3,000 (3000 calls)"
    result(res, "async_teacher_what_if", steps=100_000, measured_agreement=0.909,
           scenarios=scenarios[:1])  # fmt: skip
    (row,) = [r for r in summary.rows(res)[0] if r.source == "async_teacher_what_if"]
    assert row.baseline.endswith("no scenario meets 0.95")


def test_the_teachers_distance_from_the_heuristic_on_the_runs_own_states_is_judged(
    tmp_path: Path,
) -> None:
    res = tmp_path / "results"
    result(res, "async_teacher", main={"steps": 100_000, "agreement": 0.931}, llm_calls=1000,
           baseline_free_labels={"labels": 3000, "agreement": 0.802}, total_wall_s=5400.0,
           heuristic_on_the_same_states={"agreement": 0.93, "teacher_disagrees": 0.07})  # fmt: skip
    (row,) = [r for r in summary.rows(res)[0] if r.target == "≥ 10%"]
    assert (row.measured, row.met) == ("7.0%", False)


def test_a_superseded_run_leaves_the_summary_for_the_history(tmp_path: Path) -> None:
    """One row per current figure: a run that a newer one replaced (summary_history) is in
    benchmarks/HISTORY.md with the reason, not in BENCHMARKS.md's summary."""
    from benchmarks import summary_history

    res = tmp_path / "results"
    result(res, "llm_budget", requests=10, latency_s=1.5, fault_rate=0.1, wall_over_ideal=1.2,
           answered=10, errors=0, ideal_s=3.0, ledger_spent_usd=1.0,
           fake_usage_usd=1.0)  # fmt: skip
    result(res, "llm_calls", timesteps=100_000, llm_calls=1000, bootstrap_calls=400,
           llm_calls_in_training=600, agreement_llm=0.8, agreement_heuristic=0.88,
           noise_ceiling=0.9, wall_seconds=10.0, bootstrap_seconds=1.0,
           baseline_wall_extrapolated=99.0, baseline_steps=200)  # fmt: skip
    md, history = tmp_path / "BENCHMARKS.md", tmp_path / "HISTORY.md"
    md.write_text("# Benchmarks\n")
    assert summary.main(["--results", str(res), "--out", str(md), "--history", str(history)]) == 0
    current, old = md.read_text(), history.read_text()
    assert "LLM calls per 100,000 training steps" not in current
    assert "wall time ÷ ideal" in current
    assert "## `llm_calls`" in old and "LLM calls per 100,000 training steps" in old
    assert summary_history.SUPERSEDED["llm_calls"] in old
    assert "wall time ÷ ideal" not in old


def test_the_committed_summary_and_history_are_the_results_as_written(tmp_path: Path) -> None:
    """BENCHMARKS.md's summary block and benchmarks/HISTORY.md are what make bench-summary
    writes from the committed result files (each figure has one source)."""
    from benchmarks import summary_history

    root = Path(summary.__file__).resolve().parent.parent
    copy = tmp_path / "BENCHMARKS.md"
    copy.write_text((root / "BENCHMARKS.md").read_text())
    summary.write(copy, root / "benchmarks" / "results")
    assert copy.read_text() == (root / "BENCHMARKS.md").read_text()
    found, metas = summary.rows(root / "benchmarks" / "results")
    assert summary_history.page(found, metas) == summary_history.HISTORY.read_text()


def test_a_superseded_run_is_told_in_the_notebook_not_in_benchmarks_md() -> None:
    """BENCHMARKS.md holds each benchmark's current figure: the account of a run that a newer
    one replaced (its result file cited) is in benchmarks/NOTEBOOK.md, dated, and nowhere in
    BENCHMARKS.md."""
    from benchmarks import summary_history

    root = Path(summary.__file__).resolve().parent.parent
    current = (root / "BENCHMARKS.md").read_text()
    notebook = (root / "benchmarks" / "NOTEBOOK.md").read_text()
    for name in summary_history.SUPERSEDED:
        cited = f"benchmarks/results/{name}.json"
        assert cited not in current, name
        assert cited in notebook, name
    # Every passage of the notebook is dated: its heading or one above it names the day.
    dated: dict[int, bool] = {}
    undated, passages = [], 0
    for block in re.split(r"\n(?=#{2,4} )", notebook)[1:]:
        heading, _, body = block.partition("\n")
        level = len(heading) - len(heading.lstrip("#"))
        dated = {k: v for k, v in dated.items() if k < level}
        dated[level] = any(dated.values()) or bool(re.search(r"\b20\d\d-\d\d-\d\d\b", heading))
        if body.strip():
            passages += 1
            if not dated[level]:
                undated.append(heading)
    assert passages >= 8 and not undated, undated
