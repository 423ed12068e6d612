"""How much the surrogate may answer: coverage and agreement by confidence threshold.

The coverage table says, for each threshold of :data:`THRESHOLDS`, the share of held-out
requests whose top class probability reaches it (those the surrogate answers) and the share of
those on which it agrees with the teacher. A threshold is recommended only when it meets both
targets — it answers at least :data:`TARGET_COVERAGE` of the requests with at least
:data:`TARGET_AGREEMENT` agreement — and then the highest such one. A fit that meets them at no
threshold gets no recommendation and a plain sentence saying so: a threshold that answers a
fraction of a percent of the requests is no recommendation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

THRESHOLDS = (0.0, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 0.97, 0.99)
TARGET_COVERAGE = 0.90  # share of held-out requests answered
TARGET_AGREEMENT = 0.97  # share of those answers that agree with the teacher

Row = dict[str, float]


def coverage_table(proba: np.ndarray, y_true: np.ndarray, classes: list[int]) -> list[Row]:
    """For each threshold: the share answered (top probability ≥ it) and the agreement there."""
    top = proba.max(axis=1)
    pred = np.asarray(classes)[np.argmax(proba, axis=1)]
    rows = []
    for t in THRESHOLDS:
        answered = top >= t
        share = float(answered.mean())
        agree = (
            float((pred[answered] == y_true[answered]).mean()) if answered.any() else float("nan")
        )
        rows.append({"threshold": t, "answered": share, "agreement": agree})
    return rows


@dataclass(frozen=True)
class Recommendation:
    """The recommended ``surrogate_min_confidence`` (``None``: the targets are not met at any
    threshold) and one sentence for the output and the report that says which."""

    threshold: float | None
    summary: str


def recommend(rows: list[Row]) -> Recommendation:
    """The highest threshold of ``rows`` meeting both targets, or none and why."""
    targets = (
        f"≥ {100 * TARGET_COVERAGE:.0f}% of held-out requests with ≥ "
        f"{100 * TARGET_AGREEMENT:.0f}% agreement with the teacher"
    )
    both = [r for r in rows if _meets(r["answered"], TARGET_COVERAGE)]
    both = [r for r in both if _meets(r["agreement"], TARGET_AGREEMENT)]
    if both:
        best = max(both, key=lambda r: r["threshold"])
        return Recommendation(
            best["threshold"],
            f"recommended surrogate_min_confidence {best['threshold']:.2f}: the highest "
            f"threshold answering {targets} (it answers {100 * best['answered']:.1f}% with "
            f"{100 * best['agreement']:.1f}% agreement)",
        )
    covering = [r for r in rows if _meets(r["answered"], TARGET_COVERAGE)]
    agreeing = [r for r in rows if _meets(r["agreement"], TARGET_AGREEMENT)]
    facts = []
    if covering:
        top = max(covering, key=lambda r: r["agreement"] if _meets(r["agreement"], 0) else -1)
        facts.append(
            f"answering ≥ {100 * TARGET_COVERAGE:.0f}% it agrees at most "
            f"{100 * top['agreement']:.1f}% (threshold {top['threshold']:.2f})"
        )
    if agreeing:
        low = min(agreeing, key=lambda r: r["threshold"])
        facts.append(
            f"{100 * TARGET_AGREEMENT:.0f}% agreement needs threshold {low['threshold']:.2f}, "
            f"which answers only {100 * low['answered']:.1f}%"
        )
    else:
        facts.append(f"no threshold reaches {100 * TARGET_AGREEMENT:.0f}% agreement")
    return Recommendation(
        None,
        f"coverage target NOT reached: no threshold answers {targets} ({'; '.join(facts)}); "
        "no surrogate_min_confidence is recommended: more labels or another model would help",
    )


def _meets(value: float, target: float) -> bool:
    return not math.isnan(value) and value >= target
