"""The v1 wire contract of ``GET /budget`` and ``PUT /budget``: the shared LLM budget and the
asynchronous teacher's queue (the rest of the contract is in
``oracle_service.contract.schemas``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class Tokens(BaseModel):
    input: int
    output: int
    cache_write: int
    cache_read: int


class TeacherQueueView(BaseModel):
    """The asynchronous teacher's queue (mode ``async``): this process's, or with ORACLE_STORE
    the replicas' shared one; counters since it began. A crash never loses the ledger."""

    mode: Literal["sync", "async"] = Field(description="the chain's mode now")
    held_for_budget: bool = Field(
        description="true while the budget has nothing left: nothing is asked until it is raised"
    )
    depth: int = Field(description="observations waiting for the teacher")
    capacity: int
    in_flight: int = Field(description="background asks being answered now")
    queued: int = Field(description="offers accepted")
    duplicates: int = Field(description="offers of a prompt already waiting or being asked")
    dropped: int = Field(description="offers refused: the queue was full of more uncertain ones")
    evicted: int = Field(description="waiting observations pushed out by more uncertain ones")
    asked: int = Field(description="background asks sent to the LLM link")
    answered: int = Field(description="background asks answered (now in the cache and the log)")
    failed: dict[str, int] = Field(description="background asks the link passed on, by reason")
    calls_in_window: int = Field(description="asks started in the last window_s seconds")
    calls_per_window: int | None = Field(description="the pace; null: only the concurrency limit")
    window_s: float
    answers: dict[str, int] = Field(
        description="answers this process gave since it started, by source (cache, surrogate, ...)"
    )
    deferred: dict[str, int] = Field(
        description="of those, the stand-ins given while the teacher was asked in the background"
    )


class BudgetView(BaseModel):
    """The shared LLM budget (``GET /budget``)."""

    limit_usd: float | None = Field(description="null: unlimited")
    limit_calls: int | None = Field(description="null: unlimited")
    spent_usd: float = Field(description="priced usage of the answered LLM calls")
    reserved_usd: float = Field(description="worst cases of the calls in flight")
    uncertain_usd: float = Field(
        description="worst cases of calls that timed out (maybe billed); counts against the limit"
    )
    remaining_usd: float | None
    calls: int = Field(description="LLM requests sent, failed ones included")
    reserved_calls: int
    remaining_calls: int | None
    refused: int = Field(description="calls the budget refused")
    tokens: Tokens
    queue: TeacherQueueView | None = Field(
        default=None, description="the asynchronous teacher's queue of the process that answered"
    )


class BudgetUpdate(BaseModel):
    """``PUT /budget``: a field that is present is applied (null = unlimited)."""

    model_config = ConfigDict(extra="forbid")

    # Bounded so that they fit the ledger's SQLite columns (a fuzzer's 10**37 calls was a 500).
    limit_usd: float | None = Field(default=None, ge=0.0, le=1e12, allow_inf_nan=False)
    limit_calls: int | None = Field(default=None, ge=0, le=10**15)
    reset: bool = Field(default=False, description="zero the spend, calls and token counters")
