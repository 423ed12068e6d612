"""The figures of the local model's benchmark, from its record (estimation apart from running).

Intervals are :mod:`trainer.study.stats`'s 95% percentile bootstrap: a share over states or
episodes by :func:`~trainer.study.stats.over_episodes` (the states resampled), a mean speed
and a rate per minute by :func:`~trainer.study.stats.ratio_of_sums` (the decisions' speeds over
the decisions, the lane changes over the minutes driven, each episode drawn whole), as
``trainer.evaluate``'s summary defines them.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from oracle_service.contract.schemas import ACTION_NAMES
from trainer.study.stats import Interval, over_episodes, ratio_of_sums

PARSED = ("structured", "decision", "reminder", "rules")  # how an answer was read: parsed
FIRST = ("structured", "decision", "rules")  # ... and on the first answer, no reminder


def interval(value: Interval) -> dict[str, float | None]:
    """An interval as JSON (None for NaN)."""

    def clean(x: float) -> float | None:
        return None if math.isnan(x) else round(x, 4)

    return {"point": clean(value.point), "low": clean(value.low), "high": clean(value.high)}


def share(flags: Sequence[bool]) -> dict[str, float | None]:
    """The share of ``flags`` that are true, with its interval."""
    return interval(over_episodes([float(f) for f in flags]))


def latency(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """p50 and p99 [s] of every request of ``items`` (a reminder turn is a request of its own),
    and, where recorded, the server's mean CPU seconds per answer (reminder turns included)."""
    seconds = [s for item in items for s in item["seconds"]]
    cpu = [item["server_cpu_s"] for item in items if "server_cpu_s" in item]
    out: dict[str, Any] = {"calls": len(seconds), "p50_s": None, "p99_s": None}
    if seconds:
        p50, p99 = np.percentile(seconds, [50, 99])
        out |= {"p50_s": round(float(p50), 6), "p99_s": round(float(p99), 6)}
    if cpu:
        out["server_cpu_s_per_answer"] = round(float(np.mean(cpu)), 4)
    return out


def distribution(actions: Iterable[str | None]) -> dict[str, int]:
    """Answers per action name (``none``: no answer read), every name present."""
    counts = Counter(a or "none" for a in actions)
    return {name: counts[name] for name in (*ACTION_NAMES, "none")}


def answer_figures(items: Sequence[dict[str, Any]], heuristic: dict[int, str]) -> dict[str, Any]:
    """Latency, the share parsed (and how), agreement with the heuristic (an answer not read
    counts as a disagreement) and the answer distribution of one teacher's ``items``."""
    how = Counter(item["how"] for item in items)
    missing = [item["index"] for item in items if item["index"] not in heuristic]
    if missing:
        raise ValueError(f"no heuristic answer for states {missing[:5]}")
    agree = [item["action"] == heuristic[item["index"]] for item in items]
    return {
        "answered": len(items),
        "latency": latency(items),
        "parsed": share([item["how"] in PARSED for item in items]),
        "parsed_first_answer": share([item["how"] in FIRST for item in items]),
        "how": dict(how.most_common()),
        "agreement_with_heuristic": share(agree),
        "distribution": distribution(item["action"] for item in items),
    }


def driving_figures(episodes: Sequence[dict[str, Any]], sources: Counter[str]) -> dict[str, Any]:
    """Success, mean speed [m/s] and lane changes per minute of ``episodes`` (the records of
    ``trainer.evaluate``'s ``EpisodeResult``), with intervals, and who answered."""
    if not episodes:
        raise ValueError("no episodes to summarize")
    speed = ratio_of_sums([[e["mean_speed"] * e["decisions"] for e in episodes]],
                          [[e["decisions"] for e in episodes]])[1]  # fmt: skip
    changes = ratio_of_sums([[e["lane_changes"] for e in episodes]],
                            [[e["driving_s"] / 60.0 for e in episodes]])[1]  # fmt: skip
    answered = sum(sources.values())
    fallback = sum(n for k, n in sources.items() if k.endswith("(fallback)"))
    return {
        "episodes": len(episodes),
        "seeds": [e["seed"] for e in episodes],
        "success": share([not e["crashed"] for e in episodes]),
        "crashed_seeds": [e["seed"] for e in episodes if e["crashed"]],
        "mean_speed": interval(speed),
        "lane_changes_per_min": interval(changes),
        "decisions": sum(e["decisions"] for e in episodes),
        "answers": dict(sources.most_common()),
        "fallback_share": round(fallback / answered, 4) if answered else None,
    }


def pct(value: dict[str, float | None], digits: int = 1) -> str:
    """``"62.0% [51.0%, 70.0%]"`` of an :func:`interval` (``n/a`` when empty)."""
    return _format(value, f".{digits}%")


def num(value: dict[str, float | None], digits: int = 2) -> str:
    """``"18.20 [17.90, 18.40]"`` of an :func:`interval` (``n/a`` when empty)."""
    return _format(value, f".{digits}f")


def _format(value: dict[str, float | None], spec: str) -> str:
    point, low, high = value["point"], value["low"], value["high"]
    if point is None or low is None or high is None:
        return "n/a"
    return f"{point:{spec}} [{low:{spec}}, {high:{spec}}]"
