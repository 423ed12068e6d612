"""Counting a batch's answers at once (``Metrics.answered_many``) counts what one call of
prometheus_client's own ``observe`` per answer counts, in every bucket and the +Inf one."""

from __future__ import annotations

import math
import random

import pytest
from prometheus_client.parser import text_string_to_metric_families

from oracle_service.metrics import LATENCY_BUCKETS, Metrics


def samples(metrics: Metrics) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(metrics.render().decode())
        for s in family.samples
    }


def test_many_at_once_counts_as_one_observe_each() -> None:
    rng = random.Random(3)
    at_once, one_by_one = Metrics(), Metrics()
    seconds = [*LATENCY_BUCKETS, 0.0, 1e-9, 31.0, math.inf, math.nan]
    seconds += [rng.uniform(0, 40) for _ in range(30)]
    for s in seconds:
        for source, fallback in (("surrogate", False), ("heuristic", True)):
            count = rng.randint(1, 300)
            at_once.answered_many(source, fallback, s, count)
            answers = one_by_one.answers.labels(source, "true" if fallback else "false")
            latency = one_by_one.latency.labels(source)
            for _ in range(count):
                answers.inc()
                latency.observe(s)
    want, got = samples(one_by_one), samples(at_once)
    assert got.keys() == want.keys()
    for key, value in want.items():
        if key[0].endswith("_sum"):  # nan and inf were observed: the sums are nan
            assert math.isnan(got[key]) and math.isnan(value)
        else:
            assert got[key] == value, key
    buckets = [k for k in want if k[0].endswith("_bucket")]
    assert len({want[k] for k in buckets}) > len(LATENCY_BUCKETS)  # the buckets differ


def test_a_batch_sums_its_latencies() -> None:
    metrics = Metrics()
    metrics.answered_many("surrogate", False, 0.004, 256)
    values = samples(metrics)
    source = (("source", "surrogate"),)
    assert values[("oracle_answer_latency_seconds_count", source)] == 256
    assert values[("oracle_answer_latency_seconds_sum", source)] == pytest.approx(0.004 * 256)
    assert values[("oracle_answer_latency_seconds_bucket", (("le", "0.0025"), *source))] == 0
    assert values[("oracle_answer_latency_seconds_bucket", (("le", "0.005"), *source))] == 256
    assert values[("oracle_answers_total", (("fallback", "false"), *source))] == 256
