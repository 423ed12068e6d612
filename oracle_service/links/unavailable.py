"""A link that is named in the chain but cannot answer (not configured or not built yet)."""

from __future__ import annotations

from oracle_service.contract.schemas import LinkStatus
from oracle_service.links.base import Answer, Link, Pass, Query


class UnavailableLink(Link):
    """Always passes, saying why; a chain that names it falls through to the next link."""

    reads = "observation"  # nothing: it passes

    def __init__(
        self,
        name: str,
        why: str,
        model: str | None = None,
        teacher: bool = True,
        fault: bool = True,
    ) -> None:
        self._name = name
        self.teacher = teacher  # type: ignore[misc]
        self.fault = fault  # whether passing here makes the answer a fallback
        self._why = why
        self._model = model or name

    @property
    def name(self) -> str:  # type: ignore[override]
        return self._name

    @property
    def model(self) -> str:
        return self._model

    @property
    def available(self) -> bool:
        return False

    def status(self) -> LinkStatus:
        return LinkStatus(available=False, detail=self._why)

    async def answer(self, query: Query) -> Answer | Pass:
        return Pass(reason="unavailable", failed=self.fault, detail=self._why)
