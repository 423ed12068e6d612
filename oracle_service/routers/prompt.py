"""``POST /prompt``: the exact text that would be sent for an observation."""

from __future__ import annotations

from fastapi import APIRouter

from oracle_service.deps import ChainDep
from oracle_service.schemas import Observation, PromptResponse

router = APIRouter(tags=["prompt"])


@router.post("/prompt", response_model=PromptResponse)
async def prompt(observation: Observation, chain: ChainDep) -> PromptResponse:
    """The system and user text the chain's teacher would be asked, and its prompt_id."""
    built, model, pid = chain.prompt_for(observation)
    return PromptResponse(
        system=built.system,
        user=built.user,
        variant=observation.prompt,
        model=model,
        prompt_id=pid,
    )
