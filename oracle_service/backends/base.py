"""What every link of the answer chain has in common."""

from __future__ import annotations

import asyncio
import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

from oracle_service.prompts import Prompt, build_prompt, prompt_id
from oracle_service.scene import Scene, analyse
from oracle_service.schemas import Action, LinkStatus, Observation

log = logging.getLogger(__name__)


@dataclass(slots=True)
class Query:
    """One observation on its way down the chain, with what links derive from it."""

    observation: Observation
    scene: Scene
    prompt: Prompt
    teacher_model: str  # the model whose answers the cache serves for this chain
    prompt_id: str  # prompt_id(teacher_model, prompt)
    surrogate_min_confidence: float = 0.9

    @classmethod
    def of(
        cls, observation: Observation, teacher_model: str, surrogate_min_confidence: float = 0.9
    ) -> Query:
        """The observation's scene, its prompt and the prompt's id under ``teacher_model``."""
        scene = analyse(observation)
        prompt = build_prompt(scene, observation.prompt)
        pid = prompt_id(teacher_model, prompt)
        return cls(observation, scene, prompt, teacher_model, pid, surrogate_min_confidence)


@dataclass(frozen=True, slots=True)
class Answer:
    action: Action
    confidence: float = 1.0
    rationale: str | None = None
    source: str = ""  # set by the chain: the link that answered
    model: str = ""  # the model behind the answer (cached answers keep their origin's)
    #: The surrogate's top probability minus its second (None for other links): how sure it is
    #: between its two likeliest actions; the asynchronous teacher asks the smallest first.
    margin: float | None = None


@dataclass(slots=True)
class Pass:
    """Why a link did not answer; ``failed`` marks a fault (it sets ``fallback`` on the answer)."""

    reason: str
    failed: bool = False
    detail: str = field(default="")
    #: An answer the link would give but does not stand behind (the surrogate below its
    #: threshold). The chain uses it only when every later link passes too.
    tentative: Answer | None = None


class Link(ABC):
    """A link of the answer chain."""

    name: ClassVar[str]
    #: Whether this link's answers are the teacher's (stored in the cache under its model).
    teacher: ClassVar[bool] = False
    #: Whether answering waits on the network (an LLM): batches then ask concurrently.
    waits_on_io: ClassVar[bool] = False

    @property
    def model(self) -> str:
        """The model identity that enters the cache key of this link's answers."""
        return self.name

    @abstractmethod
    def status(self) -> LinkStatus:
        """Whether the link can answer at all, and a human-readable detail."""

    @property
    def available(self) -> bool:
        """``status().available``, cheaply (the chain asks on every request)."""
        return self.status().available

    @abstractmethod
    async def answer(self, query: Query) -> Answer | Pass:
        """Answer the query or say why not."""

    async def answer_many(self, queries: list[Query]) -> list[Answer | Pass]:
        """Answer several queries (a batch): concurrently when the link waits on the network,
        one after another otherwise. Links that can do a batch at once (the surrogate) do."""
        if self.waits_on_io:
            return list(await asyncio.gather(*(self._safe(q) for q in queries)))
        return [await self._safe(q) for q in queries]

    async def _safe(self, query: Query) -> Answer | Pass:
        try:
            return await self.answer(query)
        except Exception as exc:  # one item's fault must not fail the others
            log.exception("link %s raised on %s", self.name, query.prompt_id)
            return Pass(reason="error", failed=True, detail=f"{type(exc).__name__}: {exc}")

    async def aclose(self) -> None:  # noqa: B027 - most links hold nothing
        """Release what the link holds (clients, files)."""
