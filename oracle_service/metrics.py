"""Prometheus metrics of one service instance (its own registry, so several apps can coexist)."""

from __future__ import annotations

from typing import Any

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    disable_created_metrics,
    generate_latest,
)

# The *_created series double the output and say nothing a scraper needs here.
disable_created_metrics()

LATENCY_BUCKETS = (
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0,
    2.5, 5.0, 10.0, 30.0,
)  # fmt: skip


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter(
            "oracle_http_requests", "HTTP requests by route and status", ["route", "status"],
            registry=r,
        )  # fmt: skip
        self.answers = Counter(
            "oracle_answers", "Recommendations by answering link", ["source", "fallback"],
            registry=r,
        )  # fmt: skip
        self.latency = Histogram(
            "oracle_answer_latency_seconds", "Time to answer one observation, by source",
            ["source"], buckets=LATENCY_BUCKETS, registry=r,
        )  # fmt: skip
        self.cache_lookups = Counter(
            "oracle_cache_lookups", "Cache lookups by result", ["result"], registry=r
        )
        self.passes = Counter(
            "oracle_link_passes", "Times a link passed, by reason", ["link", "reason"],
            registry=r,
        )  # fmt: skip
        self.cache_hit_ratio = Gauge(
            "oracle_cache_hit_ratio", "Cache hits over cache lookups since start", registry=r
        )
        self.cache_hit_ratio.set_function(self._hit_ratio)
        self.chain_swaps = Counter(
            "oracle_chain_swaps", "Answer chain changes through PUT /backend", registry=r
        )
        # The asynchronous teacher (oracle_service.teacher).
        self.deferred = Counter(
            "oracle_deferred_answers",
            "Answers given at once by a stand-in while the teacher was asked in the background, "
            "by source", ["source"], registry=r,
        )  # fmt: skip
        self.queue_depth = Gauge(
            "oracle_teacher_queue_depth", "Observations waiting for the asynchronous teacher",
            registry=r,
        )  # fmt: skip
        self.queue_events = Counter(
            "oracle_teacher_queue_offers",
            "Offers to the teacher queue by outcome (queued, duplicate, dropped, evicted)",
            ["event"], registry=r,
        )  # fmt: skip
        self.queue_asks = Counter(
            "oracle_teacher_queue_asks",
            "Background asks of the teacher by result (answered, or the link's pass reason)",
            ["result"], registry=r,
        )  # fmt: skip
        self.queue_calls_in_window = Gauge(
            "oracle_teacher_queue_calls_in_window",
            "Background asks started in the current pacing window", registry=r,
        )  # fmt: skip
        self._children: dict[tuple[str, bool], tuple[Any, Any]] = {}
        self._hit = self.cache_lookups.labels("hit")
        self._miss = self.cache_lookups.labels("miss")

    def _hit_ratio(self) -> float:
        hits = self._hit._value.get()
        total = hits + self._miss._value.get()
        return hits / total if total else 0.0

    def answered_many(self, source: str, fallback: bool, seconds: float, count: int) -> None:
        """``count`` answers by ``source``, each after ``seconds`` (a batch's items answered
        together): counted at once, not one locked increment per item and series."""
        children = self._children.get((source, fallback))
        if children is None:  # label lookups cost; keep the children per (source, fallback)
            children = (
                self.answers.labels(source, "true" if fallback else "false"),
                self.latency.labels(source),
            )
            self._children[(source, fallback)] = children
        children[0].inc(count)
        _observe(children[1], seconds, count)

    def answered_elsewhere(self, source: str, count: int) -> None:
        """``count`` answers by ``source`` given by another process (the label worker), whose
        latencies this process did not see."""
        self.answers.labels(source, "false").inc(count)

    def cache_lookup(self, hit: bool, count: int = 1) -> None:
        (self._hit if hit else self._miss).inc(count)

    def render(self) -> bytes:
        return generate_latest(self.registry)

    def samples(self) -> dict[str, list[tuple[dict[str, str], float]]]:
        """Every sample of the registry by sample name (``oracle_answers_total``, ...), with
        its labels: what :meth:`render` writes, as values (``GET /stats``, the history)."""
        out: dict[str, list[tuple[dict[str, str], float]]] = {}
        for family in self.registry.collect():
            for sample in family.samples:
                out.setdefault(sample.name, []).append((sample.labels, sample.value))
        return out


def _observe(histogram: Any, amount: float, count: int) -> None:
    """``count`` observations of ``amount`` in a histogram's child: what ``count`` calls of its
    ``observe`` would count (its sum up to rounding), in one increment of its sum and one of its
    bucket. prometheus_client's ``observe`` takes no count; this reads the child's buckets as
    its ``observe`` does (tests/oracle_service/test_metrics.py holds the two alike), and falls
    back to ``observe`` where a version keeps them otherwise."""
    try:
        bounds, buckets, total = histogram._upper_bounds, histogram._buckets, histogram._sum
    except AttributeError:  # pragma: no cover - another prometheus_client
        for _ in range(count):
            histogram.observe(amount)
        return
    total.inc(amount * count)
    for bound, bucket in zip(bounds, buckets, strict=True):
        if amount <= bound:
            bucket.inc(count)
            return
    buckets[-1].inc(count)  # NaN, as observe counts it
