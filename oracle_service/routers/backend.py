"""``GET /backend`` and ``PUT /backend``: read and swap the answer chain at run time."""

from __future__ import annotations

from fastapi import APIRouter

from oracle_service.chain import ChainConfig
from oracle_service.deps import AdminKey, ChainDep
from oracle_service.schemas import BackendConfig, BackendState

router = APIRouter(tags=["backend"])


def _state(chain: ChainDep) -> BackendState:
    config = chain.config
    return BackendState.model_validate(
        {
            "chain": list(config.chain),
            "surrogate_min_confidence": config.surrogate_min_confidence,
            "links": {name: link.status() for name, link in chain.links.items()},
        }
    )


@router.get("/backend", response_model=BackendState)
async def get_backend(chain: ChainDep) -> BackendState:
    """The answer chain, the surrogate threshold and the status of every link."""
    return _state(chain)


@router.put(
    "/backend",
    response_model=BackendState,
    dependencies=[AdminKey],
    responses={401: {"description": "no X-Admin-Key"}, 403: {"description": "wrong key"}},
)
async def put_backend(config: BackendConfig, chain: ChainDep) -> BackendState:
    """Replace the answer chain and threshold atomically (needs ``X-Admin-Key``)."""
    chain.swap(
        ChainConfig(
            chain=tuple(config.chain), surrogate_min_confidence=config.surrogate_min_confidence
        )
    )
    return _state(chain)
