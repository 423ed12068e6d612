"""``POST /recommend`` and ``POST /recommend/batch``: the hot routes.

Both take only the request, so ``OracleRoute`` calls them directly (see
``oracle_service.http.routers._route``); ``/recommend`` reads its body with ``read_body``, the batch
route with :func:`~oracle_service.http.batch_body.read_batch` (the same rules and answers, less
CPU, and the batch's rows stacked for the surrogate); the answer is serialized once.
"""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import Request, Response

from oracle_service.contract.body import OFF_LOOP_BYTES
from oracle_service.contract.schemas import (
    MAX_BATCH,
    BatchRequest,
    BatchResponse,
    ErrorDetail,
    Observation,
    Recommendation,
)
from oracle_service.http.batch_body import read_batch
from oracle_service.http.deps import chain_of
from oracle_service.http.routers._route import body_schema, oracle_router, read_body, whole_body

router = oracle_router("recommend")

_ERRORS: dict[int | str, dict[str, Any]] = {
    413: {"description": "body or batch over its limit", "model": ErrorDetail},
    422: {
        "description": "malformed observation: each problem with its field and reason",
        "model": ErrorDetail,
    },
    503: {
        "description": "no link of the answer chain could answer (see Retry-After)",
        "model": ErrorDetail,
    },
}


@router.post(
    "/recommend",
    response_model=Recommendation,
    responses=_ERRORS,
    openapi_extra=body_schema(Observation),
)
async def recommend(request: Request) -> Response:
    """One observation → the action a careful driver would take."""
    observation = await read_body(request, Observation)
    answer = await chain_of(request).recommend(observation)
    return Response(answer.model_dump_json(), media_type="application/json")


@router.post(
    "/recommend/batch",
    response_model=BatchResponse,
    responses=_ERRORS,
    openapi_extra=body_schema(BatchRequest),
    description=f"Up to {MAX_BATCH} observations → their recommendations, in the same order.",
)
async def recommend_batch(request: Request) -> Response:
    body = await whole_body(request)  # read_body's rules, by read_batch's fast way
    batch = (
        await asyncio.to_thread(read_batch, body)
        if len(body) > OFF_LOOP_BYTES
        else read_batch(body)
    )
    answers = await chain_of(request).answer_batch(batch.items)
    return Response(answers.json(), media_type="application/json")
