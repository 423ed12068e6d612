"""Summary rows of the local model's benchmarks (issue 30): the local model as a teacher beside
the heuristic and the prompt-reading fakes (``benchmarks.local_llm``), and the prompt variants
compared on its answers (``benchmarks.prompt_variants``). Kept apart from
:mod:`benchmarks.summary`, which lists them with the others."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from benchmarks.local_llm.figures import num, pct
from benchmarks.summary_row import Row

LOCAL = "local"


def _ms(seconds: float | None) -> str:
    return "n/a" if seconds is None else f"{1000 * seconds:,.0f} ms"


def local_llm(r: dict[str, Any]) -> Iterator[Row]:
    """Per state set: the local model's latency and agreement (constrained), its parsed share
    free and constrained; per setting: its driving, each beside the same run's baseline."""
    by = {(a["states"], a["teacher"], a["mode"]): a for a in r["answers"]}
    for states in dict.fromkeys(a["states"] for a in r["answers"]):
        mine = by.get((states, LOCAL, "json_object"))
        free = by.get((states, LOCAL, "off"))
        careful = by.get((states, "careful", "json_object"))
        assertive = by.get((states, "assertive", "json_object"))
        if mine is not None:
            lat = mine["latency"]
            yield Row(
                f"local model per call, `{states}` states, json_object (p50 / p99)",
                f"{_ms(lat['p50_s'])} / {_ms(lat['p99_s'])} ({lat['calls']:,} calls)",
                f"careful fake, same server kind: {_ms(careful['latency']['p50_s'])}"
                if careful else "",
                "",
                None,
                "local_llm",
            )  # fmt: skip
            fakes = "; ".join(
                f"{f['teacher']} fake: {pct(f['agreement_with_heuristic'])}"
                for f in (careful, assertive) if f is not None
            )  # fmt: skip
            yield Row(
                f"local model = heuristic, `{states}` states ({mine['answered']}), json_object",
                pct(mine["agreement_with_heuristic"]),
                fakes,
                "",
                None,
                "local_llm",
            )
        if mine is not None or free is not None:
            yield Row(
                f"local model's answers parsed, `{states}` states: free / json_object",
                f"{pct(free['parsed']) if free else 'n/a'} ({free['answered'] if free else 0}) / "
                f"{pct(mine['parsed']) if mine else 'n/a'} ({mine['answered'] if mine else 0})",
                f"careful fake: {pct(careful['parsed'])}" if careful else "",
                "",
                None,
                "local_llm",
            )
    drives = {(d["setting"], d["driver"]): d for d in r.get("driving", [])}
    for (setting, driver), d in drives.items():
        if driver != LOCAL:
            continue
        base = drives.get((setting, "heuristic"))
        baseline = (
            f"heuristic, same seeds: {pct(base['success'], 0)} at "
            f"{base['mean_speed']['point']:.1f} m/s" if base else ""
        )  # fmt: skip
        yield Row(
            f"local model driving `{setting}` via the oracle (success, speed; {d['episodes']} "
            "episodes)",
            f"{pct(d['success'], 0)} at {num(d['mean_speed'], 1)} m/s; heuristic fallback "
            f"{d['fallback_share'] if d['fallback_share'] is not None else 'n/a'}",
            baseline,
            "",
            None,
            "local_llm",
        )


def prompt_variants(r: dict[str, Any]) -> Iterator[Row]:
    """Q3 without RL: how often two prompt variants give the same action."""
    f = r["figures"]
    pairs = "; ".join(f"{p['a']} vs {p['b']} {pct(p['agreement'])}" for p in f["pairs"])
    yield Row(
        f"Q3 without RL: same action in two prompt variants, {r['teacher']} teacher "
        f"({r['mode']}), {f['states']:,} states",
        pairs or "n/a",
        "",
        "",
        None,
        "prompt_variants",
    )


FIGURES = {"local_llm": local_llm, "prompt_variants": prompt_variants}
