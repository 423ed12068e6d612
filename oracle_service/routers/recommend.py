"""``POST /recommend`` and ``POST /recommend/batch``."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from oracle_service.chain import AnswerChain
from oracle_service.schemas import BatchRequest, BatchResponse, Observation, Recommendation

router = APIRouter(tags=["recommend"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    413: {"description": "body or batch over its limit"},
    503: {"description": "no link of the answer chain could answer (see Retry-After)"},
}


@router.post("/recommend", response_model=Recommendation, responses=_ERRORS)
async def recommend(observation: Observation, request: Request) -> Recommendation:
    """One observation → the action a careful driver would take."""
    # The chain is read off app.state directly: this is the hot path, and a dependency costs
    # more to resolve than a cached answer.
    chain: AnswerChain = request.app.state.chain
    return await chain.recommend(observation)


@router.post("/recommend/batch", response_model=BatchResponse, responses=_ERRORS)
async def recommend_batch(batch: BatchRequest, request: Request) -> BatchResponse:
    """Up to 1024 observations → their recommendations, in the same order."""
    chain: AnswerChain = request.app.state.chain
    items = [await chain.recommend(observation) for observation in batch.items]
    return BatchResponse.model_construct(items=items)
