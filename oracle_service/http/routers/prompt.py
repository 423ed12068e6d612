"""``POST /prompt``: the exact text that would be sent for an observation."""

from __future__ import annotations

from fastapi import Request

from oracle_service.contract.schemas import ErrorDetail, Observation, PromptResponse
from oracle_service.http.deps import ChainDep
from oracle_service.http.routers._route import body_schema, oracle_router, read_body

router = oracle_router("prompt")


@router.post(
    "/prompt",
    response_model=PromptResponse,
    openapi_extra=body_schema(Observation),
    responses={422: {"description": "malformed observation", "model": ErrorDetail}},
)
async def prompt(request: Request, chain: ChainDep) -> PromptResponse:
    """The system and user text the chain's teacher would be asked, and its prompt_id."""
    observation = await read_body(request, Observation)
    built, model, pid = chain.prompt_for(observation)
    return PromptResponse(
        system=built.system,
        user=built.user,
        variant=observation.prompt,
        model=model,
        prompt_id=pid,
    )
