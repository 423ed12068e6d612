"""The coverage table's recommendation: a threshold only when it meets both targets."""

from __future__ import annotations

import numpy as np

from surrogate.coverage import THRESHOLDS, coverage_table, recommend

ROWS = [
    {"threshold": 0.0, "answered": 1.0, "agreement": 0.975},
    {"threshold": 0.9, "answered": 0.95, "agreement": 0.99},
    {"threshold": 0.97, "answered": 0.91, "agreement": 0.995},
    {"threshold": 0.99, "answered": 0.80, "agreement": 1.0},
]


def test_the_highest_threshold_meeting_both_targets() -> None:
    chosen = recommend(ROWS)
    assert chosen.threshold == 0.97  # most agreement that still answers 90 %
    assert "recommended surrogate_min_confidence 0.97" in chosen.summary
    assert "answers 91.0% with 99.5% agreement" in chosen.summary


def test_no_recommendation_when_the_coverage_target_is_missed() -> None:
    # The weak fit of the issue: 97 % agreement only at 0.90, which answers 0.3 %.
    weak = [
        {"threshold": 0.0, "answered": 1.0, "agreement": 0.73},
        {"threshold": 0.5, "answered": 0.60, "agreement": 0.85},
        {"threshold": 0.9, "answered": 0.003, "agreement": 1.0},
        {"threshold": 0.99, "answered": 0.0, "agreement": float("nan")},
    ]
    chosen = recommend(weak)
    assert chosen.threshold is None
    assert "coverage target NOT reached" in chosen.summary
    assert "agrees at most 73.0% (threshold 0.00)" in chosen.summary
    assert "needs threshold 0.90, which answers only 0.3%" in chosen.summary
    never = recommend([dict(r, agreement=0.5) for r in ROWS])
    assert never.threshold is None and "no threshold reaches 97% agreement" in never.summary


def test_table_from_probabilities() -> None:
    proba = np.array([[0.95, 0.05], [0.6, 0.4], [0.2, 0.8], [0.5, 0.5]])
    rows = coverage_table(proba, np.array([3, 3, 3, 1]), classes=[1, 3])
    assert [r["threshold"] for r in rows] == list(THRESHOLDS)
    at = {r["threshold"]: r for r in rows}
    assert at[0.0]["answered"] == 1.0 and at[0.0]["agreement"] == 0.5  # rows 3 and 4
    assert at[0.7] == {"threshold": 0.7, "answered": 0.5, "agreement": 0.5}
    assert at[0.99]["answered"] == 0.0 and np.isnan(at[0.99]["agreement"])
