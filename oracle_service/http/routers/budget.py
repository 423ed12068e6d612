"""``GET /budget`` and ``PUT /budget``: the shared LLM budget."""

from __future__ import annotations

from typing import Any

from fastapi import Request

from oracle_service.budget import BudgetState
from oracle_service.budget.schemas import BudgetUpdate, BudgetView, TeacherQueueView, Tokens
from oracle_service.contract.schemas import ErrorDetail
from oracle_service.domain.chain import AnswerChain
from oracle_service.http.deps import AdminKey, ChainDep, LedgerDep
from oracle_service.http.routers._route import body_schema, oracle_router, read_body

router = oracle_router("budget")
_NO_LEDGER: dict[int | str, dict[str, Any]] = {
    503: {"description": "no budget ledger (the cache directory is unusable)", "model": ErrorDetail}
}


def view(state: BudgetState, chain: AnswerChain | None = None) -> BudgetView:
    u = state.usage
    queue = None
    if chain is not None and chain.queue is not None:
        queue = TeacherQueueView(
            mode=chain.config.mode,
            answers=dict(chain.answer_counts),
            deferred=dict(chain.deferred_counts),
            **chain.queue.view(),
        )
    return BudgetView(
        limit_usd=state.limit_usd,
        limit_calls=state.limit_calls,
        spent_usd=state.spent_usd,
        reserved_usd=state.reserved_usd,
        uncertain_usd=state.uncertain_usd,
        remaining_usd=state.remaining_usd,
        calls=state.calls,
        reserved_calls=state.reserved_calls,
        remaining_calls=state.remaining_calls,
        refused=state.refused,
        tokens=Tokens(
            input=u.input_tokens,
            output=u.output_tokens,
            cache_write=u.cache_write_tokens,
            cache_read=u.cache_read_tokens,
        ),
        queue=queue,
    )


@router.get("/budget", response_model=BudgetView, responses=_NO_LEDGER)
async def get_budget(ledger: LedgerDep, chain: ChainDep) -> BudgetView:
    """Limit, spent, reserved, calls and tokens of the LLM budget shared by every process, and
    this process's asynchronous teacher queue."""
    return view(await ledger.state(), chain)


@router.put(
    "/budget",
    response_model=BudgetView,
    dependencies=[AdminKey],
    openapi_extra=body_schema(BudgetUpdate),
    responses={
        401: {"description": "no X-Admin-Key", "model": ErrorDetail},
        403: {"description": "wrong key", "model": ErrorDetail},
        422: {"description": "a limit out of range", "model": ErrorDetail},
        507: {"description": "the disk under the cache directory is full", "model": ErrorDetail},
        **_NO_LEDGER,
    },
)
async def put_budget(request: Request, ledger: LedgerDep, chain: ChainDep) -> BudgetView:
    """Raise (or lower) the limits and/or reset the counters (needs ``X-Admin-Key``)."""
    update = await read_body(request, BudgetUpdate)
    changes: dict[str, Any] = {
        name: getattr(update, name)
        for name in ("limit_usd", "limit_calls")
        if name in update.model_fields_set
    }
    return view(await ledger.update(reset=update.reset, **changes), chain)
