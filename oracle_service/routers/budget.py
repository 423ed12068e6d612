"""``GET /budget`` and ``PUT /budget``: the shared LLM budget."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request

from oracle_service.budget import BudgetLedger, BudgetState
from oracle_service.deps import AdminKey
from oracle_service.schemas import BudgetUpdate, BudgetView, Tokens

router = APIRouter(tags=["budget"])


def _ledger(request: Request) -> BudgetLedger:
    ledger: BudgetLedger | None = request.app.state.ledger
    if ledger is None:
        raise HTTPException(503, request.app.state.ledger_error or "no budget ledger")
    return ledger


def view(state: BudgetState) -> BudgetView:
    u = state.usage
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
    )


@router.get("/budget", response_model=BudgetView)
async def get_budget(request: Request) -> BudgetView:
    """Limit, spent, reserved, calls and tokens of the LLM budget shared by every process."""
    return view(_ledger(request).state())


@router.put(
    "/budget",
    response_model=BudgetView,
    dependencies=[AdminKey],
    responses={401: {"description": "no X-Admin-Key"}, 403: {"description": "wrong key"}},
)
async def put_budget(update: BudgetUpdate, request: Request) -> BudgetView:
    """Raise (or lower) the limits and/or reset the counters (needs ``X-Admin-Key``)."""
    changes: dict[str, Any] = {
        name: getattr(update, name)
        for name in ("limit_usd", "limit_calls")
        if name in update.model_fields_set
    }
    return view(_ledger(request).update(reset=update.reset, **changes))
