"""What every link of the answer chain has in common."""

from __future__ import annotations

import asyncio
import logging
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from oracle_service.contract.schemas import Action, ActionName, LinkStatus, Observation
from oracle_service.domain.heuristic.safety import unsafe_actions
from oracle_service.domain.prompts import Prompt, build_prompt, prompt_id
from oracle_service.domain.scene import Scene, analyse
from oracle_service.domain.stacked import Source, Stacked

if TYPE_CHECKING:
    from numpy.typing import NDArray

log = logging.getLogger(__name__)

Reads = Literal["observation", "scene", "prompt_id"]
#: The fewest scene-less highway queries analysed as one batch (:meth:`Query.derive_unsafe`):
#: below it, numpy's cost per call outweighs the scenes it saves (measured, CPU per item against
#: a scene and its analysis: break-even at about 10, two thirds at 16, an eighth at 256).
VECTOR_MIN = 16


class Query:
    """One observation on its way down the chain, with what links derive from it.

    The scene, the prompt and its id are computed when a link first reads them, then kept:
    the surrogate reads none of them (its features come from the observation), so a batch it
    answers builds no prompt text, and the prompt id exists only where a cache or an LLM
    asked for it (:attr:`prompt_id_if_built`, what a recommendation shows). Its
    :attr:`unsafe` actions (every recommendation's) come from the scene, or for a batch whose
    scenes no link built, from :func:`derive_unsafe`'s analysis of the whole batch at once."""

    __slots__ = (
        "_observation",
        "_prompt",
        "_prompt_id",
        "_scene",
        "_unsafe",
        "source",
        "surrogate_min_confidence",
        "teacher_model",
    )

    def __init__(
        self,
        observation: Observation | None,  # None: the one at ``source``, built when read
        teacher_model: str,  # the model whose answers the cache serves for this chain
        surrogate_min_confidence: float = 0.9,
        *,
        prompt_id: str | None = None,  # prompt_id(teacher_model, prompt), when already known
        source: Source | None = None,
    ) -> None:
        if observation is None and source is None:
            raise ValueError("a query needs its observation or the stacked batch holding it")
        self._observation = observation
        self.teacher_model = teacher_model
        self.surrogate_min_confidence = surrogate_min_confidence
        self._scene: Scene | None = None
        self._prompt: Prompt | None = None
        self._prompt_id = prompt_id
        self._unsafe: list[ActionName] | None = None
        #: Where the observation is stacked with its batch's (:class:`Stacked`: the batch
        #: route's reader, or the surrogate's features): the batch and its index there. The
        #: surrogate and the unsafe analysis of the batch read its arrays there.
        self.source = source

    @classmethod
    def of(
        cls, observation: Observation, teacher_model: str, surrogate_min_confidence: float = 0.9
    ) -> Query:
        """The query of ``observation`` for a chain whose cache serves ``teacher_model``."""
        return cls(observation, teacher_model, surrogate_min_confidence)

    def __repr__(self) -> str:
        return f"Query({self.env}, {self.teacher_model}, {self._prompt_id})"

    @property
    def observation(self) -> Observation:
        """The observation (built from its stacked batch when first read)."""
        observation = self._observation
        if observation is None:
            stack, k = self.source  # type: ignore[misc]  # one of the two is set (__init__)
            observation = self._observation = stack[k]
        return observation

    @property
    def env(self) -> str:
        """``observation.env``, without building the observation."""
        observation = self._observation
        if observation is not None:
            return observation.env
        stack, k = self.source  # type: ignore[misc]  # one of the two is set (__init__)
        return stack.envs[k]

    def detach(self) -> None:
        """Let go of the stacked batch (its observation built first): what a query kept
        beyond its request does (the teacher queue's), so that it holds no batch's arrays."""
        self.observation  # noqa: B018 - built and kept
        self.source = None

    @property
    def scene(self) -> Scene:
        if self._scene is None:
            self._scene = analyse(self.observation)
        return self._scene

    @property
    def prompt(self) -> Prompt:
        if self._prompt is None:
            self._prompt = build_prompt(self.scene, self.observation.prompt)
        return self._prompt

    @property
    def prompt_id(self) -> str:
        """The cache key of the prompt under :attr:`teacher_model`."""
        if self._prompt_id is None:
            self._prompt_id = prompt_id(self.teacher_model, self.prompt)
        return self._prompt_id

    @property
    def prompt_id_if_built(self) -> str | None:
        """:attr:`prompt_id` if a link has read it, else None (nothing is computed)."""
        return self._prompt_id

    @property
    def unsafe(self) -> list[ActionName]:
        """The actions the safety analysis finds unsafe here (``Recommendation.unsafe``)."""
        if self._unsafe is None:
            self._unsafe = unsafe_actions(self.scene)
        return self._unsafe

    @staticmethod
    def derive_unsafe(queries: Sequence[Query]) -> None:
        """Compute :attr:`unsafe` for every query. Where at least :data:`VECTOR_MIN` highway
        queries have no scene (the surrogate answered them), they are analysed together from
        their stacked batch's arrays (:func:`~oracle_service.links.safety_arrays.stacked_unsafe`:
        the same names, in a fraction of a scene's cost); the others from their scenes."""
        bare = [q for q in queries if q._unsafe is None and q._scene is None and q.env == "highway"]
        if len(bare) >= VECTOR_MIN:
            try:  # numpy: installed wherever a surrogate is (the `serve` extra)
                from oracle_service.links.safety_arrays import stacked_unsafe
            except ImportError:  # pragma: no cover - an oracle without numpy
                pass
            else:
                stack = Stacked.gather([q.source for q in bare])
                if stack is None:
                    stack = Stacked.of([q.observation for q in bare])
                for query, unsafe in zip(bare, stacked_unsafe(stack), strict=True):
                    query._unsafe = unsafe
        for query in queries:
            query.unsafe  # noqa: B018 - computed and kept

    @staticmethod
    def derive(queries: Sequence[Query], what: Reads) -> None:
        """Compute ``what`` (and what it is made from) for every query, one step at a time over
        the batch: each step run over all items before the next is about 15 % faster than all
        steps item by item (measured on a batch of 256)."""
        if what == "observation":
            return
        for query in queries:
            query.scene  # noqa: B018 - computed and kept
        if what == "prompt_id":
            for query in queries:
                query.prompt  # noqa: B018
            for query in queries:
                query.prompt_id  # noqa: B018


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


@dataclass(frozen=True, slots=True)
class StackedAnswers:
    """A link's answers to a whole stacked batch at once (:meth:`Link.answer_stacked`): the
    items it answers as arrays (their positions in the batch, ``accepted``, and each one's
    action index, confidence and margin), and for every other item (positions ``rest``, in
    order) its :class:`Answer` or :class:`Pass` as :meth:`Link.answer_many` gives it."""

    accepted: NDArray[Any]  # [A] intp
    actions: NDArray[Any]  # [A] int64, Action indices
    confidences: NDArray[Any]  # [A] float64
    margins: NDArray[Any]  # [A] float64
    rest: list[int]
    results: list[Answer | Pass]

    def answer(self, j: int) -> Answer:
        """The ``j``-th accepted answer as an :class:`Answer`."""
        return Answer(
            action=Action(int(self.actions[j])),
            confidence=float(self.confidences[j]),
            margin=float(self.margins[j]),
        )


class Link(ABC):
    """A link of the answer chain."""

    name: ClassVar[str]
    #: Whether this link's answers are the teacher's (stored in the cache under its model).
    teacher: ClassVar[bool] = False
    #: Whether answering waits on the network (an LLM): batches then ask concurrently.
    waits_on_io: ClassVar[bool] = False
    #: What :meth:`answer` reads of a query: ``"prompt_id"`` (and the prompt: the cache, an
    #: LLM), ``"scene"`` (the heuristic) or ``"observation"`` alone (the surrogate). The chain
    #: derives it for the whole batch before asking (:meth:`Query.derive`); a link may still
    #: read more, which is then computed item by item.
    reads: ClassVar[Reads] = "prompt_id"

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

    def answer_stacked(self, stack: Stacked, threshold: float) -> StackedAnswers | None:
        """Answer a whole stacked batch (whose queries all have ``surrogate_min_confidence``
        ``threshold``) at once, as arrays, without a query per item; None where the link
        answers item by item (every link but the surrogate): the chain then asks
        :meth:`answer_many`. Called only for the first link of a chain."""
        return None

    async def _safe(self, query: Query) -> Answer | Pass:
        try:
            return await self.answer(query)
        except Exception as exc:  # one item's fault must not fail the others
            log.exception("link %s raised on %s", self.name, query.prompt_id)
            return Pass(reason="error", failed=True, detail=f"{type(exc).__name__}: {exc}")

    async def aclose(self) -> None:  # noqa: B027 - most links hold nothing
        """Release what the link holds (clients, files)."""
