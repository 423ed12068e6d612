"""The v1 wire contract of the figures ``GET /dashboard`` shows that no other route had:
``GET /stats`` (the counters of ``/metrics`` as JSON), ``GET /stats/history`` (those counters
sampled over the last hour), ``GET /label`` (the recent label jobs) and ``GET /backend/swaps``
(the served surrogate's swaps). The rest of the contract is in
``oracle_service.contract.schemas`` and ``oracle_service.budget.schemas``.

Figures of one process carry its ``replica``; the label jobs are the shared store's (with
``ORACLE_STORE``, every replica's).
"""

from __future__ import annotations

from pydantic import BaseModel, Field

from oracle_service.contract.schemas import LabelStatus

REPLICA = (
    "the process that answered: with ORACLE_STORE its id in the store (host-pid-nonce), "
    "else host-pid"
)


class SourceCounts(BaseModel):
    """One answering link's answers since this process started."""

    answered: int = Field(description="recommendations this link gave")
    fallback: int = Field(description="of those, given after an earlier link failed")
    deferred: int = Field(description="of those, stand-ins while the teacher was asked")
    latency_sum_s: float = Field(description="[s] summed answer latency (mean: over answered)")


class CacheCounts(BaseModel):
    hits: int
    misses: int
    hit_ratio: float = Field(description="hits over lookups; 0 before any lookup")


class QueueCounts(BaseModel):
    """The asynchronous teacher's queue as this process counted it (``/budget`` has the
    queue's whole view, shared between replicas with a store)."""

    depth: int = Field(description="observations waiting for the teacher")
    offers: dict[str, int] = Field(description="offers by outcome: queued, duplicate, dropped, …")
    asks: dict[str, int] = Field(description="background asks by result (answered, or why not)")
    calls_in_window: int = Field(description="background asks started in the pacing window")


class Stats(BaseModel):
    """``GET /stats``: what ``GET /metrics`` exports (Prometheus text), as JSON, for one
    process, counted since it started."""

    replica: str = Field(description=REPLICA)
    version: str
    started: float = Field(description="[s since the epoch] when this process started")
    now: float = Field(description="[s since the epoch] when this answer was made")
    answers: dict[str, SourceCounts] = Field(description="by answering link")
    cache: CacheCounts
    passes: dict[str, dict[str, int]] = Field(description="link → why it passed → times")
    requests: dict[str, dict[str, int]] = Field(description="route → HTTP status → requests")
    chain_swaps: int = Field(description="answer chain changes (PUT /backend, a store's change)")
    teacher_queue: QueueCounts
    tensorboard_url: str | None = Field(
        description="where the training curves are (ORACLE_TENSORBOARD_URL); null: not set"
    )


class HistorySample(BaseModel):
    """The counters at one moment: totals since the process started (a rate is the change
    between two samples over the time between them)."""

    t: float = Field(description="[s since the epoch] when the sample was taken")
    answers: dict[str, int] = Field(description="recommendations by answering link")
    fallback: int = Field(description="of all answers, given after an earlier link failed")
    deferred: int = Field(description="of all answers, stand-ins while the teacher was asked")
    cache_hits: int
    cache_misses: int
    llm_calls: int | None = Field(
        description="LLM calls the budget counted (shared by every replica with ORACLE_STORE); "
        "null: the ledger did not answer"
    )
    spent_usd: float | None = Field(description="[USD] spent of the budget; null: as llm_calls")
    refused: int | None = Field(description="LLM calls the budget refused; null: as llm_calls")
    queue_depth: int = Field(description="observations waiting for the asynchronous teacher")
    queue_dropped: int = Field(description="offers the teacher queue dropped, full")


class StatsHistory(BaseModel):
    """``GET /stats/history``: the counters of ``GET /stats`` and ``GET /budget`` sampled every
    ``every_s`` seconds by the process that answered (``replica``), oldest first, at most
    ``keep`` samples: the last hour at the default ``ORACLE_HISTORY_EVERY_S`` of 10 s."""

    replica: str = Field(description=REPLICA)
    every_s: float = Field(description="[s] between two samples (ORACLE_HISTORY_EVERY_S)")
    keep: int = Field(description="samples kept at most; older ones are dropped")
    samples: list[HistorySample]


class LabelJob(LabelStatus):
    created: float = Field(description="[s since the epoch]")
    finished: float | None = Field(description="[s since the epoch]; null while running")


class LabelJobs(BaseModel):
    """``GET /label``: the label jobs created last, newest first, and every running one (from
    the shared store with ORACLE_STORE)."""

    jobs: list[LabelJob]
    running: int = Field(description="jobs of the list still running")


class SurrogateSwap(BaseModel):
    """One model the surrogate link started serving, with the figures its file carries."""

    at: float = Field(description="[s since the epoch] when it was loaded")
    model_id: str = Field(description="model kind, feature set and a hash of its data")
    file: str = Field(description="the model file's name (not where it lies)")
    scores: dict[str, float] = Field(
        description="the held-out scores surrogate.fit wrote in the file (accuracy, macro_f1, …)"
    )
    recommended_min_confidence: float | None = Field(
        description="the threshold the file recommends"
    )
    train_rows: int | None = Field(description="rows the model was fitted on")
    size_bytes: int
    load_seconds: float


class SurrogateSwaps(BaseModel):
    """``GET /backend/swaps``: the models this process's surrogate link served, newest first
    (at most the last 100)."""

    replica: str = Field(description=REPLICA)
    serving: str | None = Field(description="model_id served now; null: none")
    swaps: list[SurrogateSwap]
