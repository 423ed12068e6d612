"""``POST /recommend`` and ``POST /recommend/batch``."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from starlette.routing import Route

from oracle_service.chain import AnswerChain
from oracle_service.routers._body import body_schema, read_body
from oracle_service.schemas import (
    BatchRequest,
    BatchResponse,
    ErrorDetail,
    Observation,
    Recommendation,
)

router = APIRouter(tags=["recommend"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    413: {"description": "body or batch over its limit"},
    422: {
        "description": "malformed observation: each problem with its field and reason",
        "model": ErrorDetail,
    },
    503: {"description": "no link of the answer chain could answer (see Retry-After)"},
}


@router.post(
    "/recommend",
    response_model=Recommendation,
    responses=_ERRORS,
    openapi_extra=body_schema(Observation),
)
async def recommend(request: Request) -> Response:
    """One observation → the action a careful driver would take."""
    # The hot path: the body is validated from its bytes, the chain read off app.state (a
    # dependency costs more to resolve than a cached answer), the answer serialized once.
    observation = await read_body(request, Observation)
    chain: AnswerChain = request.app.state.chain
    answer = await chain.recommend(observation)
    return Response(answer.model_dump_json(), media_type="application/json")


@router.post(
    "/recommend/batch",
    response_model=BatchResponse,
    responses=_ERRORS,
    openapi_extra=body_schema(BatchRequest),
)
async def recommend_batch(request: Request) -> Response:
    """Up to 1024 observations → their recommendations, in the same order."""
    batch = await read_body(request, BatchRequest)
    chain: AnswerChain = request.app.state.chain
    items = await chain.recommend_many(batch.items)
    return Response(
        BatchResponse.model_construct(items=items).model_dump_json(), media_type="application/json"
    )


#: The same two endpoints as plain Starlette routes, put ahead of their FastAPI routes by
#: ``create_app``. The endpoints take the raw request and validate the body themselves, so
#: FastAPI's per-request work (solving the endpoint's dependencies, wrapping its call) buys
#: nothing here and costs more than a cached answer does. The FastAPI routes stay registered:
#: they are what /docs and /openapi.json describe. Errors still go through the app's handlers.
FAST_ROUTES = [
    Route("/recommend", recommend, methods=["POST"]),
    Route("/recommend/batch", recommend_batch, methods=["POST"]),
]
