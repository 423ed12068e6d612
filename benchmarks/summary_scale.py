"""Summary rows of the second round's benchmarks: the replicas on one Redis (issue 16), the
asynchronous teacher's training rate and its agreement with a prompt-reading teacher (issue 15).
Kept apart from :mod:`benchmarks.summary`, which lists them with the others."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from benchmarks.summary_row import Row, spread


def replicas(r: dict[str, Any]) -> Iterator[Row]:
    if "store" in r:
        s = r["store"]
        files = max(s["req_per_s_by_round"]["files"])
        yield Row(
            "`/recommend` from the Redis store ÷ the embedded disk cache, memory cache off",
            f"{s['ratio_redis_vs_files']:.2f} ({spread(s['ratio_by_round'])})",
            f"disk cache, same run: best {files:,} req/s",
            f"≥ {s['target']:.2f}",
            s["ratio_redis_vs_files"] >= s["target"],
            "replicas",
        )
    if "balancer" in r:
        b = r["balancer"]
        direct = max(b["req_per_s_by_round"]["direct-1"])
        yield Row(
            "three replicas on one Redis behind nginx ÷ one replica direct (2 cores)",
            f"{b['ratio_nginx3_vs_direct1']:.2f} ({spread(b['ratio_nginx3_vs_direct1_by_round'])};"
            f" one behind nginx: {b['ratio_nginx1_vs_direct1']:.2f})",
            f"one replica direct: best {direct:,} req/s",
            "",
            None,
            "replicas",
        )
    if "ledger" in r:
        led = r["ledger"]
        yield Row(
            "LLM link bookkeeping per call on Redis (lock, reserve, settle, release)",
            f"{led['redis']['overhead_ms']:.2f} ms ({100 * led['redis']['share_of_llm_call']:.2f}%"
            f" of a {led['llm_call_s']} s call)",
            f"SQLite ledger: {led['sqlite']['overhead_ms']:.2f} ms",
            "",
            None,
            "replicas",
        )


def async_throughput(r: dict[str, Any]) -> Iterator[Row]:
    ratio = r["async_over_heuristic"]
    rates = r["steps_per_s_by_round"]["heuristic"]
    yield Row(
        f"DQN steps/s, async mode with a {r['latency_s']} s LLM ÷ the in-process heuristic chain",
        f"{ratio:.3f} ({spread(r['async_over_heuristic_by_round'])};"
        f" {r['llm_calls_during_the_async_runs']:,} LLM calls meanwhile)",
        f"heuristic chain: {min(rates):.1f}–{max(rates):.1f} steps/s",
        "≥ 0.90",
        ratio >= 0.90,
        "async_throughput",
    )


def async_teacher(r: dict[str, Any]) -> Iterator[Row]:
    main, steps = r["main"], r["main"]["steps"]
    baselines = [f"free heuristic labels ({r['baseline_free_labels']['labels']:,}): "
                 f"{r['baseline_free_labels']['agreement']:.3f}"]  # fmt: skip
    if "baseline_no_distiller" in r:
        baselines.append(f"no distiller (replayed): {r['baseline_no_distiller']['agreement']:.3f}")
    elif r.get("replay") == "not finished":
        baselines.append("no distiller: its replay not finished")
    pace = float(r.get("args", {}).get("pace", 1.0))  # a run from before --pace: even pace
    spread = "over the whole run" if pace >= 1.0 else f"over its first {pace:.0%}"
    last = (r.get("distiller") or {}).get("last") or {}
    every = r.get("args", {}).get("distill_every", "100")
    # A distiller from before 2026-12-24 made a round only when --every new labels were in.
    rounds = f"a round every {every} labels"
    rounds += " or on a spent budget" if "trigger" in last else ""
    yield Row(
        f"agreement with the prompt-reading teacher on all {steps:,} training steps, async mode, "
        f"{r['llm_calls']:,} LLM calls spread {spread}, {rounds}",
        f"{main['agreement']:.3f}",
        "; ".join(baselines),
        "≥ 0.95",
        main["agreement"] >= 0.95,
        "async_teacher",
    )
    if (h := r.get("heuristic_on_the_same_states")) is not None:
        yield Row(
            f"assertive prompt teacher ≠ heuristic on that run's own {steps:,} training states",
            f"{100 * h['teacher_disagrees']:.1f}%",
            "",
            "≥ 10%",
            h["teacher_disagrees"] >= 0.10,
            "async_teacher",
        )
    wall, paused = r.get("total_wall_s_without_pauses", r["total_wall_s"]), r.get("paused_s", 0)
    yield Row(
        f"wall time of that {steps:,}-step run, bootstrap and refits included"
        + (f" ({paused:,.0f} s of pauses left out)" if paused else ""),
        f"{wall:,.0f} s ({wall / 3600:.1f} h)",
        "",
        "",
        None,
        "async_teacher",
    )


def async_teacher_what_if(r: dict[str, Any]) -> Iterator[Row]:
    by_name = {s["name"]: s for s in r["scenarios"]}
    as_run = by_name.get("as run")
    best = max(r["scenarios"], key=lambda s: s["agreement"])
    meeting = [s for s in r["scenarios"] if s["agreement"] >= 0.95]
    cheapest = min(meeting, key=lambda s: s["calls"]) if meeting else None
    if cheapest is None:
        meets = "no scenario meets 0.95"
    else:
        meets = f"fewest calls that meet 0.95: {cheapest['calls']:,} ({cheapest['name']})"
    simulated = f"{as_run['agreement']:.3f} / " if as_run else ""
    if r.get("measured_agreement") is None:  # a stand-in's states (benchmarks.async_teacher.proxy)
        where = f"{r['steps']:,} stand-in training states (another run's, see its file)"
        beside = f"the heuristic: {r['heuristic_agreement']:.3f}; {meets}"
    else:
        where = f"the run's {r['steps']:,} recorded steps"
        beside = f"measured: {r['measured_agreement']:.3f}; {meets}"
    yield Row(
        f"that agreement simulated offline on {where}: as run / the best scenario",
        simulated + f"{best['agreement']:.3f} ({best['name']}, {best['calls']:,} calls)",
        beside,
        "",
        None,
        "async_teacher_what_if",
    )


FIGURES = {
    "replicas": replicas,
    "async_throughput": async_throughput,
    "async_teacher": async_teacher,
    "async_teacher_what_if": async_teacher_what_if,
    "async_teacher_what_if_proxy": async_teacher_what_if,
}
"""The rows of each of these benchmarks' result files, by file name (for the summary)."""
