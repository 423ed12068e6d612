"""``GET /backend`` and ``PUT /backend``: read and swap the answer chain at run time."""

from __future__ import annotations

from fastapi import HTTPException, Request

from oracle_service.budget import Usage
from oracle_service.contract.schemas import (
    BackendConfig,
    BackendState,
    ErrorDetail,
    LinkPrice,
    LinkState,
)
from oracle_service.domain.chain import ChainConfig
from oracle_service.errors import ModelRefused
from oracle_service.http.deps import AdminKey, ChainDep, chain_config_of
from oracle_service.http.routers._route import body_schema, oracle_router, read_body
from oracle_service.links.base import Link
from oracle_service.links.llm import LLMLink
from oracle_service.links.surrogate import SurrogateLink

router = oracle_router("backend")


def _state(chain: ChainDep) -> BackendState:
    config = chain.config
    surrogate = chain.links["surrogate"]
    current = surrogate.current if isinstance(surrogate, SurrogateLink) else None
    return BackendState.model_validate(
        {
            "chain": list(config.chain),
            "surrogate_min_confidence": config.surrogate_min_confidence,
            "surrogate_path": current.path if current is not None else None,
            "mode": config.mode,
            "links": {name: _link_state(link) for name, link in chain.links.items()},
        }
    )


def _link_state(link: Link) -> LinkState:
    status = link.status()
    price = None
    if isinstance(link, LLMLink):  # each rate as the ledger charges a million tokens of it
        rates = {
            kind: link.price.cost(Usage(**{f"{kind}_tokens": 1_000_000}))
            for kind in ("input", "output", "cache_write", "cache_read")
        }
        price = LinkPrice(model=link.model_name, **rates)
    return LinkState(available=status.available, detail=status.detail, price=price)


@router.get("/backend", response_model=BackendState)
async def get_backend(request: Request, chain: ChainDep) -> BackendState:
    """The answer chain, the surrogate threshold and the status of every link (with a shared
    store: the chain last stored by any replica)."""
    await chain_config_of(request).refresh()
    return _state(chain)


@router.put(
    "/backend",
    response_model=BackendState,
    dependencies=[AdminKey],
    openapi_extra=body_schema(BackendConfig),
    responses={
        401: {"description": "no X-Admin-Key", "model": ErrorDetail},
        403: {"description": "wrong key", "model": ErrorDetail},
        422: {
            "description": "bad chain, or a surrogate model file the oracle refuses",
            "model": ErrorDetail,
        },
        503: {
            "description": "the shared store (ORACLE_STORE) is unreachable or refuses writes",
            "model": ErrorDetail,
        },
    },
)
async def put_backend(request: Request, chain: ChainDep) -> BackendState:
    """Replace the answer chain and threshold atomically (needs ``X-Admin-Key``).

    With ``surrogate_path`` the model file is loaded and checked first (off the event loop);
    if it is refused the answer is 422 with the reason and nothing changes."""
    config = await read_body(request, BackendConfig)
    new = ChainConfig(
        chain=tuple(config.chain),
        surrogate_min_confidence=config.surrogate_min_confidence,
        mode=config.mode or chain.config.mode,
    )  # validated before anything is loaded
    stored = chain_config_of(request)
    # Before a model is loaded here: a store that cannot take the change (away, or refusing
    # writes) gets none of it made.
    await stored.check_writable()
    if config.surrogate_path is not None:
        link = chain.links["surrogate"]
        if not isinstance(link, SurrogateLink):  # pragma: no cover - tests may replace links
            raise HTTPException(422, "this oracle's surrogate link cannot load models")
        try:
            await link.load_off_loop(config.surrogate_path)
        except ModelRefused as exc:
            raise HTTPException(422, str(exc)) from exc
    await stored.publish(new, config.surrogate_path)
    return _state(chain)
