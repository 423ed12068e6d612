"""``POST /recommend`` and ``POST /recommend/batch``."""

from __future__ import annotations

from fastapi import APIRouter

from oracle_service.deps import ApiKey, ChainDep
from oracle_service.schemas import BatchRequest, BatchResponse, Observation, Recommendation

router = APIRouter(tags=["recommend"], dependencies=[ApiKey])

_ERRORS = {
    413: {"description": "body or batch over its limit"},
    503: {"description": "no link of the answer chain could answer (see Retry-After)"},
}


@router.post("/recommend", response_model=Recommendation, responses=_ERRORS)
async def recommend(observation: Observation, chain: ChainDep) -> Recommendation:
    """One observation → the action a careful driver would take."""
    return await chain.recommend(observation)


@router.post("/recommend/batch", response_model=BatchResponse, responses=_ERRORS)
async def recommend_batch(batch: BatchRequest, chain: ChainDep) -> BatchResponse:
    """Up to 1024 observations → their recommendations, in the same order."""
    items = [await chain.recommend(observation) for observation in batch.items]
    return BatchResponse.model_construct(items=items)
