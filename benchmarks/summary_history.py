"""Which benchmark runs are current, and the history page of the runs newer ones replaced.

The summary at the top of BENCHMARKS.md holds one row per current figure, judged against its
current target. A result file listed in :data:`SUPERSEDED` is a run that a newer run, with
another setting or on changed code, replaced as the answer to its question; its rows go to
``benchmarks/HISTORY.md`` with the reason, written by the same ``python -m benchmarks.summary``
(``make bench-summary``). The result files themselves stay; the accounts of those runs, as
written at the time, are in the hand-written ``benchmarks/NOTEBOOK.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from benchmarks.summary_row import Row

#: A replaced run's result file (its name without .json), and what replaced it.
SUPERSEDED: dict[str, str] = {
    "llm_calls": "the first round's LLM-calls benchmark (sync mode, a fake Claude answering as "
    "the heuristic with 10% hashed noise, refits by surrogate.refit); issue 15's `async_teacher` "
    "run is the headline now (`make bench-calls`); its code, `benchmarks/llm_calls/` with its "
    "`make bench-calls-noisy`, was retired in issue 28 (in git history up to commit abe5277)",
    "async_teacher-even-pace": "the 1,000 calls spread evenly over the run (`--pace 1`); the "
    "calls in the first quarter (`--pace 0.25`) are the default since 2026-12-22",
    "async_teacher-round-every-100": "a distiller round only every 100 new labels; the round on "
    "a spent budget (`--round-when-spent`) is the default since 2026-12-24",
    "async_teacher_what_if_proxy": "simulated on another run's stand-in states before "
    "bench-calls recorded its own; `async_teacher_what_if` simulates on the run's own steps",
    "prompt_teacher-before-prompt-change": "the prompt-reading teacher before the prompt changes "
    "of 2026-12-16; `prompt_teacher` measures it after them",
}

HISTORY = Path(__file__).resolve().parent / "HISTORY.md"
HEADER = "| figure | measured | baseline, same run | target | met | when, where, how |"


def is_current(row: Row) -> bool:
    return row.source not in SUPERSEDED


def render(rows: list[Row], metas: dict[str, dict[str, Any]]) -> str:
    """The summary table of ``rows``, each with when, where and how its run was measured."""
    lines = [HEADER, "|---|---|---|---|---|---|"]
    for r in rows:
        met = {True: "**yes**", False: "**no**", None: "—"}[r.met]
        meta = metas.get(r.source, {})
        how = (
            f"{meta.get('date', '?')}; {meta.get('machine', '?')}; `{meta.get('command', '?')}`"
            if r.source
            else ""
        )
        lines.append(f"| {r.figure} | {r.measured} | {r.baseline} | {r.target} | {met} | {how} |")
    return "\n".join(lines)


def page(rows: list[Row], metas: dict[str, dict[str, Any]]) -> str:
    """benchmarks/HISTORY.md: the rows of every superseded run, grouped by run, with why."""
    old = [r for r in rows if not is_current(r)]
    lines = [
        "# Benchmarks: superseded runs",
        "",
        "<!-- Written by `python -m benchmarks.summary` (make bench-summary) from",
        "     benchmarks/results/*.json and benchmarks/summary_history.py: do not edit. -->",
        "",
        "Runs that a newer run replaced as the answer to their question, judged against the "
        "targets of their time. The current figures are in the summary at the top of "
        "BENCHMARKS.md; the accounts of these runs, as written at the time, are in "
        "benchmarks/NOTEBOOK.md.",
        "",
    ]
    for source in dict.fromkeys(r.source for r in old):
        lines += [
            f"## `{source}`",
            "",
            f"Replaced: {SUPERSEDED[source]}.",
            "",
            render([r for r in old if r.source == source], metas),
            "",
        ]
    if not old:
        lines += ["No run is superseded.", ""]
    return "\n".join(lines)


def write(rows: list[Row], metas: dict[str, dict[str, Any]], path: Path = HISTORY) -> str:
    text = page(rows, metas)
    path.write_text(text, encoding="utf-8")
    return text
