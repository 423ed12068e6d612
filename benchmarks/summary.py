"""Every benchmark's headline figure in one table, written into BENCHMARKS.md.

Each benchmark saves its report to ``benchmarks/results/<name>.json`` with the date, the
machine and the command (:func:`benchmarks._util.save_result`). This reads them all and
replaces the part of BENCHMARKS.md between the ``summary`` markers with one table: the figure,
the baseline it was measured against in the same run, the target, whether it is met, and when,
where and how it was measured. A benchmark that has not been run yet gets a row saying so.

    .venv/bin/python -m benchmarks.summary [--results benchmarks/results] [--out BENCHMARKS.md]
        [--history benchmarks/HISTORY.md]

``make bench`` runs every benchmark and then this.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from benchmarks import summary_history, summary_local_llm, summary_scale
from benchmarks._util import RESULTS
from benchmarks.summary_row import Row, spread
from oracle_service.contract.schemas import ENV_NAMES

ROOT = Path(__file__).resolve().parent.parent
BEGIN = "<!-- summary:begin (written by `python -m benchmarks.summary`) -->"
END = "<!-- summary:end -->"


Figures = Callable[[dict[str, Any]], Iterator[Row]]


def _recommend(r: dict[str, Any]) -> Iterator[Row]:
    rps = r["req_per_s"]
    ratio = r["ratio_vs_trivial"]
    rounds = r.get("ratio_vs_trivial_by_round")
    varied = f"{spread(rounds)}; " if rounds else ""
    yield Row(
        "`/recommend` from the cache vs a trivial FastAPI endpoint (req/s ratio)",
        f"{ratio:.2f} ({varied}best {rps['oracle']:,} req/s)",
        f"trivial endpoint, same body: {rps['trivial']:,} req/s",
        "≥ 0.70",
        ratio >= 0.70,
        "recommend_throughput",
    )
    startup = r["startup_process_to_ready_s"]
    yield Row(
        "oracle start-up, process start to `/ready` 200",
        f"{startup:.2f} s",
        "",
        "< 2 s",
        startup < 2.0,
        "recommend_throughput",
    )


def _surrogate(r: dict[str, Any]) -> Iterator[Row]:
    obs = r.get("obs_per_s_median") or r["obs_per_s"]
    rounds = (r.get("obs_per_s_by_round") or {}).get("surrogate")
    spread = f" (median of {len(rounds)} rounds, {min(rounds):,}–{max(rounds):,})" if rounds else ""
    yield Row(
        f"`/recommend/batch` of {r['batch']} on the surrogate tier (observations/s)",
        f"{obs['surrogate']:,}{spread}",
        f"heuristic chain, same server: {obs['heuristic']:,} ({r['surrogate_vs_heuristic']:.2f}×)",
        "≥ 30,000",  # issue 27 (it was 10,000)
        obs["surrogate"] >= 30_000,
        "surrogate_throughput",
    )


def _paired(r: dict[str, Any], key: str) -> str:
    """``0.973`` or, for a paired-rounds run, ``0.973 (median of 6 paired rounds, 0.91–1.02)``."""
    rounds = r.get(f"{key}_by_round")
    if not rounds:
        return f"{r[key]:.3f}"
    return (
        f"{r[key]:.3f} (median of {len(rounds)} paired rounds, {min(rounds):.2f}–{max(rounds):.2f})"
    )


#: The paired training figures: (key, figure, baseline configuration, target, minimum).
_TRAINING = (
    ("shaped_over_unshaped_1env", "DQN env steps/s, shaped ÷ unshaped, 1 env",
     "unshaped, 1 env", "≥ 0.95", 0.95),
    ("two_envs_over_one_unshaped", "DQN env steps/s, `--n-envs 2` ÷ 1 (unshaped)",
     "unshaped, 1 env", "≥ 1.6", 1.6),
    ("shaped_over_unshaped_2envs",
     "DQN env steps/s, shaped ÷ unshaped, 2 envs on 2 cores (the oracle server shares them)",
     "unshaped, 2 envs", "", None),
)  # fmt: skip


def _training(r: dict[str, Any], source: str) -> Iterator[Row]:
    steps = r["steps_per_s"]
    for key, figure, baseline, target, minimum in _TRAINING:
        value = r.get(key)
        if value is None:
            continue
        base = f"{baseline}: {steps[baseline]:.1f} steps/s"
        if key == "shaped_over_unshaped_1env" and r.get("a_a_unshaped_1env") is not None:
            base += f"; A/A pair (unshaped vs itself): {r['a_a_unshaped_1env']:.3f}"
        met = value >= minimum if minimum is not None else None
        yield Row(figure, _paired(r, key), base, target, met, source)
    gain = r.get("overlap_gain_1env")
    if gain is not None:
        yield Row(
            "DQN env steps/s, trainer's overlapped loop ÷ SB3's order, 1 env / 2 envs (unshaped)",
            f"{gain:.2f} / {r.get('overlap_gain_2envs') or float('nan'):.2f}",
            f"SB3 order: shaped ÷ unshaped {r.get('sb3_order_shaped_over_unshaped_1env')}, "
            f"2 envs ÷ 1 {r.get('sb3_order_two_envs_over_one')}",
            "",
            None,
            source,
        )


def _llm_calls(r: dict[str, Any]) -> Iterator[Row]:
    n = r["timesteps"]
    per_100k = r["llm_calls"] * 100_000 / n
    yield Row(
        f"LLM calls per 100,000 training steps, cache → surrogate → LLM ({n:,} steps run)",
        f"{per_100k:,.0f}: the run's budget ({r['bootstrap_calls']} bootstrap + "
        f"{r['llm_calls_in_training']} in training)",
        "one call per step: 100,000",
        "≤ 1,000",
        per_100k <= 1000,
        "llm_calls",
    )
    yield Row(
        "agreement with the LLM on the steps it was not asked",
        f"{r['agreement_llm']:.3f} (with the noise-free heuristic: {r['agreement_heuristic']:.3f})",
        f"ceiling {r['noise_ceiling']:.2f}: {1 - r['noise_ceiling']:.0%} of the LLM's answers "
        "are unlearnable noise",
        "≥ 0.95",
        r["agreement_llm"] >= 0.95,
        "llm_calls",
    )
    yield Row(
        f"training wall time for {n:,} steps, chain vs one LLM call per step",
        f"{r['wall_seconds'] + r['bootstrap_seconds']:,.0f} s",
        f"one call per step: {r['baseline_wall_extrapolated']:,.0f} s (extrapolated from "
        f"{r['baseline_steps']} steps)",
        "",
        None,
        "llm_calls",
    )


def _llm_budget(r: dict[str, Any]) -> Iterator[Row]:
    ratio = r["wall_over_ideal"]
    same = abs(r["ledger_spent_usd"] - r["fake_usage_usd"]) < 1e-9
    yield Row(
        f"{r['requests']:,} requests on a {r['latency_s']} s LLM with {r['fault_rate']:.0%} 529s: "
        "wall time ÷ ideal",
        f"{ratio:.2f} ({r['answered']}/{r['requests']} answered, {r['errors']} errors)",
        f"ideal: distinct prompts × latency ÷ concurrency = {r['ideal_s']:.1f} s",
        "≤ 1.5",
        ratio <= 1.5 and r["errors"] == 0,
        "llm_budget",
    )
    yield Row(
        "budget ledger spend vs the fake provider's own usage",
        f"${r['ledger_spent_usd']:.4f}",
        f"fake's usage: ${r['fake_usage_usd']:.4f}",
        "equal",
        same,
        "llm_budget",
    )


def _heuristic(r: dict[str, Any], source: str) -> Iterator[Row]:
    seeds = f"seeds {r['seed0']}..{r['seed0'] + r['episodes'] - 1}"
    by = {(s["env"], s["policy"]): s for s in r["results"]}
    for env in ENV_NAMES:
        mine = by.get((env, "heuristic"))
        if mine is None:
            continue
        base = by.get((env, "keep-distance")) or by.get((env, "idle"))
        baseline = (
            f"{base['policy']}: {base['success_rate']:.0%} at {base['mean_speed']:.1f} m/s"
            if base is not None
            else ""
        )
        success, speed = mine["success_rate"], mine["mean_speed"]
        # Issue 2's target (issue 2 ended blocked on it); no ended or open issue states another.
        if env == "highway":
            target, met = "≥ 95% at ≥ 20 m/s", success >= 0.95 and speed >= 20.0
        else:
            target, met = "", None
        yield Row(
            f"heuristic driver, {env}, {seeds} (success, mean speed)",
            f"{success:.0%} at {speed:.1f} m/s",
            baseline,
            target,
            met,
            source,
        )


def _prompt_teacher(r: dict[str, Any], source: str) -> Iterator[Row]:
    """The prompt-reading teacher: careful's match and assertive's disagreement with the
    heuristic on the training states, and each teacher's DiLu driving against the heuristic's."""
    states = r["training_states"]
    n = states["careful"]["states"]
    when = " (before the prompt changes)" if "before" in source else ""
    yield Row(
        f"careful prompt teacher = heuristic, {n} training states{when}",
        f"{states['careful']['match_rate']:.1%}",
        "",
        "≥ 95%",
        states["careful"]["match_rate"] >= 0.95,
        source,
    )
    yield Row(
        f"assertive prompt teacher ≠ heuristic, {n} training states{when}",
        f"{states['assertive']['disagreement_rate']:.1%}",
        "",
        "≥ 10%",
        states["assertive"]["disagreement_rate"] >= 0.10,
        source,
    )
    by = {(d["setting"], d["driver"].split()[0]): d for d in r.get("driving", [])}
    base = by.get(("dilu", "heuristic"))
    for profile in ("careful", "assertive"):
        mine = by.get(("dilu", profile))
        if mine is None:
            continue
        baseline = ""
        if base is not None:
            baseline = (
                f"heuristic, same seeds: {base['success_rate']:.0%} at "
                f"{base['mean_speed']:.1f} m/s ({base['episodes']} episodes)"
            )
        careful = profile == "careful" and base is not None
        yield Row(
            f"{profile} prompt teacher driving DiLu's setting via the oracle (success, speed)"
            f"{when}",
            f"{mine['success_rate']:.0%} at {mine['mean_speed']:.1f} m/s "
            f"({mine['episodes']} episodes)",
            baseline,
            "success ≥ heuristic's" if careful else "",
            mine["success_rate"] >= base["success_rate"] if careful and base else None,
            source,
        )


def _label_latency(r: dict[str, Any]) -> Iterator[Row]:
    idle, labeling = r["idle"]["p99_ms"], r["labeling"]["p99_ms"]
    yield Row(
        f"cached `/recommend` p99 at 200 req/s while {r['items']:,} heuristic items are labeled",
        f"{labeling:.1f} ms ({r['p99_ratio']:.2f}× idle; {r['errors']} errors)",
        f"idle, same load: {idle:.1f} ms",
        "≤ 3× idle",
        r["p99_ratio"] <= 3.0 and r["errors"] == 0,
        "label_latency",
    )
    yield Row(
        "`/label` jobs' rate under that load ÷ standalone",
        f"{r['rate_ratio']:.2f} ({r['loaded_items_per_s']:,} items/s)",
        f"standalone: {r['standalone_items_per_s']:,} items/s",
        "≥ 0.50",
        r["rate_ratio"] >= 0.5,
        "label_latency",
    )


def _macbf(r: dict[str, Any]) -> Iterator[Row]:
    ev = r["eval"]
    best = "macbf+refine" if "macbf+refine" in ev else "macbf"
    lqr = ev.get("lqr")
    safety, seconds = ev[best]["safety"], ev[best]["seconds"]
    yield Row(
        f"MACBF safety ratio and time, {r['agents']} agents × {r['steps']} steps ({best})",
        f"{safety:.4f} in {seconds:.1f} s",
        f"LQR: {lqr['safety']:.4f} in {lqr['seconds']:.1f} s" if lqr else "",
        "≥ 0.98 in ≤ 60 s" if r["agents"] >= 1024 else "",
        safety >= 0.98 and seconds <= 60.0 if r["agents"] >= 1024 else None,
        "macbf_bench",
    )


SINGLE: dict[str, Figures] = {
    "recommend_throughput": _recommend,
    "surrogate_throughput": _surrogate,
    "llm_calls": _llm_calls,
    "llm_budget": _llm_budget,
    "label_latency": _label_latency,
    "macbf_bench": _macbf,
    **summary_scale.FIGURES,
    **summary_local_llm.FIGURES,
}
ORDER = (
    "recommend_throughput",
    "surrogate_throughput",
    "training_throughput",
    "llm_calls",
    "llm_budget",
    "label_latency",
    "async_teacher",
    "async_teacher_what_if",
    "async_teacher_what_if_proxy",
    "async_throughput",
    "replicas",
    "heuristic_driver",
    "prompt_teacher",
    "local_llm",
    "prompt_variants",
    "macbf_bench",
)


def rows(results: Path) -> tuple[list[Row], dict[str, dict[str, Any]]]:
    """The table's rows and each result file's ``_meta``, by file name."""
    files = {p.stem: json.loads(p.read_text()) for p in sorted(results.glob("*.json"))}
    out: list[Row] = []
    metas = {name: data.get("_meta", {}) for name, data in files.items()}
    for bench in ORDER:
        mine = sorted(n for n in files if n == bench or n.startswith(bench + "-"))
        if not mine:
            out.append(Row(f"`{bench}`", "not run yet", "", "", None, ""))
            continue
        if bench == "training_throughput":  # each figure from the newest run that has it
            newest = sorted(mine, key=lambda n: str(metas[n].get("date", "")), reverse=True)
            figures: dict[str, Row] = {}
            for name in newest:
                for row in _training(files[name], name):
                    figures.setdefault(row.figure, row)
            out.extend(figures.values())
            continue
        for name in mine:
            data = files[name]
            try:
                if bench == "heuristic_driver":
                    out.extend(_heuristic(data, name))
                elif bench == "prompt_teacher":
                    out.extend(_prompt_teacher(data, name))
                else:
                    out.extend(replace(r, source=name) for r in SINGLE[bench](data))
            except (KeyError, TypeError) as exc:
                raise ValueError(f"{results / name}.json lacks {exc} (an older format?)") from exc
    return out, metas


def table(results: Path) -> str:
    """The current rows' table (a superseded run's rows are in benchmarks/HISTORY.md)."""
    found, metas = rows(results)
    return summary_history.render([r for r in found if summary_history.is_current(r)], metas)


def write(markdown: Path, results: Path) -> str:
    """Replace the summary block of ``markdown`` (inserted after the title when missing)."""
    text = markdown.read_text() if markdown.exists() else "# Benchmarks\n"
    block = (
        f"{BEGIN}\n\n## Summary\n\nThe headline figure of every benchmark, from "
        f"`benchmarks/results/*.json`, against its current target; the runs that newer ones "
        f"replaced are in benchmarks/HISTORY.md, and the earlier runs' accounts, as written at "
        f"the time, in benchmarks/NOTEBOOK.md. The sections below give each benchmark's method, "
        f"command, current conditions and what limits it.\n\n"
        f"{table(results)}\n\n{END}"
    )
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        new = head + block + tail
    else:
        title, _, body = text.partition("\n")
        new = f"{title}\n\n{block}\n{body}"
    markdown.write_text(new)
    return new


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--out", type=Path, default=ROOT / "BENCHMARKS.md")
    parser.add_argument("--history", type=Path, default=summary_history.HISTORY)
    args = parser.parse_args(argv)
    if not args.results.is_dir():
        print(f"error: no results directory {args.results}; run a benchmark first", file=sys.stderr)
        return 2
    try:
        write(args.out, args.results)
        found, metas = rows(args.results)
        summary_history.write(found, metas, args.history)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(table(args.results))
    print(f"\nwritten into {args.out}; the superseded runs into {args.history}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
