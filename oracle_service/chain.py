"""The answer chain: observation → Scene → prompt → the first link that answers.

The chain's configuration (which links, in which order, and the surrogate's threshold) is one
immutable :class:`ChainConfig`; ``PUT /backend`` replaces it with a single reference swap, and
every request reads it once at its start, so a request never sees half of an old chain and
half of a new one.

Cache keys. The cache serves the answers of the chain's *teacher*: the first link after the
cache whose answers are worth keeping (an LLM, or the heuristic), preferring one that is
available. Every teacher answer is stored under ``prompt_id(model, prompt)`` of the model that
gave it, so a fallback answer (say the heuristic's while the LLM's budget is spent) is never
served later as if the LLM had said it.

Last resort. When every link passes, a link that passed with a ``tentative`` answer (the
surrogate below its threshold) answers after all, flagged ``fallback``: a guess the model was
not sure of is worth more to a trainer than no answer. Without one the request fails (503).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass

from oracle_service.backends.base import Answer, Link, Pass, Query
from oracle_service.backends.cache import AnswerCache
from oracle_service.errors import BackendUnavailable, ConfigError
from oracle_service.metrics import Metrics
from oracle_service.prompts import Prompt, build_prompt, prompt_id
from oracle_service.scene import analyse
from oracle_service.schemas import LINK_NAMES, Observation, Recommendation

log = logging.getLogger(__name__)

FALLBACK_MODEL = "heuristic"  # cache key model when a chain names no teacher at all


@dataclass(frozen=True, slots=True)
class ChainConfig:
    chain: tuple[str, ...]
    surrogate_min_confidence: float = 0.9

    def __post_init__(self) -> None:
        if not self.chain:
            raise ConfigError("the answer chain is empty; name at least one link")
        unknown = [name for name in self.chain if name not in LINK_NAMES]
        if unknown:
            raise ConfigError(f"unknown link(s) {unknown}; known: {', '.join(LINK_NAMES)}")
        if len(set(self.chain)) != len(self.chain):
            raise ConfigError(f"a link appears twice in the chain {list(self.chain)}")
        if not 0.0 <= self.surrogate_min_confidence <= 1.0:
            raise ConfigError(
                f"surrogate_min_confidence must be in [0, 1], got {self.surrogate_min_confidence}"
            )


class AnswerChain:
    """Walks the configured links for each observation and records what happened."""

    def __init__(
        self,
        links: dict[str, Link],
        config: ChainConfig,
        metrics: Metrics,
        cache: AnswerCache | None = None,
    ) -> None:
        missing = [name for name in LINK_NAMES if name not in links]
        if missing:
            raise ConfigError(f"no link object for {missing}")
        self.links = links
        self.metrics = metrics
        self.cache = cache
        self._config = config

    @property
    def config(self) -> ChainConfig:
        return self._config

    def swap(self, config: ChainConfig) -> ChainConfig:
        """Install a new configuration atomically; returns the old one."""
        old, self._config = self._config, config
        self.metrics.chain_swaps.inc()
        log.info("answer chain %s -> %s", ",".join(old.chain), ",".join(config.chain))
        return old

    def teacher(self, config: ChainConfig | None = None) -> Link | None:
        config = config or self._config
        teachers = [self.links[name] for name in config.chain if self.links[name].teacher]
        for link in teachers:
            if link.available:
                return link
        return teachers[0] if teachers else None

    def teacher_model(self, config: ChainConfig | None = None) -> str:
        link = self.teacher(config)
        return link.model if link is not None else FALLBACK_MODEL

    def prompt_for(self, observation: Observation) -> tuple[Prompt, str, str]:
        """The prompt the chain's teacher would be sent, its model and its prompt_id."""
        prompt = build_prompt(analyse(observation), observation.prompt)
        model = self.teacher_model()
        return prompt, model, prompt_id(model, prompt)

    def _query(self, observation: Observation, config: ChainConfig, model: str) -> Query:
        return Query.of(observation, model, config.surrogate_min_confidence)

    def _record(self, name: str, result: Answer | Pass, reasons: list[str]) -> None:
        """Count one link's result (and say why it passed)."""
        if name == "cache":
            self.metrics.cache_lookup(isinstance(result, Answer))
        if isinstance(result, Pass):
            self.metrics.passes.labels(name, result.reason).inc()
            reasons.append(f"{name}: {result.reason}")

    def _settle(
        self, name: str, link: Link, query: Query, result: Answer, fallback: bool, start: float
    ) -> Recommendation:
        """Cache a teacher's answer under its own model and build the recommendation."""
        if link.teacher and self.cache is not None:
            same = link.model == query.teacher_model
            key = query.prompt_id if same else prompt_id(link.model, query.prompt)
            self.cache.set(key, _stamped(result, name, link.model))
        elapsed = time.perf_counter() - start
        self.metrics.answered(name, fallback, elapsed)
        return Recommendation.model_construct(
            action=int(result.action),
            label=result.action.name,
            source=name,
            confidence=result.confidence,
            prompt_id=query.prompt_id,
            latency_ms=elapsed * 1000.0,
            rationale=result.rationale,
            fallback=fallback,
        )

    @staticmethod
    def _unavailable(config: ChainConfig, reasons: list[str]) -> BackendUnavailable:
        return BackendUnavailable(
            f"no link of the chain {','.join(config.chain)} could answer ({'; '.join(reasons)})"
        )

    async def recommend(
        self, observation: Observation, config: ChainConfig | None = None
    ) -> Recommendation:
        """Answer one observation (with ``config``'s chain instead of the service's, when given),
        or raise :class:`BackendUnavailable`: :meth:`recommend_many` of one."""
        return (await self.recommend_many((observation,), config))[0]

    async def recommend_many(
        self, observations: Sequence[Observation], config: ChainConfig | None = None
    ) -> list[Recommendation]:
        """Answer a batch in order, link by link: each link gets every item that the links
        before it passed on, at once (:meth:`Link.answer_many`: one prediction for the whole
        batch on the surrogate, concurrent calls on an LLM). Each item still walks the chain in
        order, so it gets the answer it would get alone. Raises :class:`BackendUnavailable` when
        an item finds no answer (the first such item's reasons)."""
        start = time.perf_counter()
        # Read once: a concurrent swap does not affect this request.
        config = config if config is not None else self._config
        model = self.teacher_model(config)
        walks = [_Walk(self._query(o, config, model)) for o in observations]
        if not walks:
            return []
        pending = walks
        for name in config.chain:
            link = self.links[name]
            try:
                if len(pending) == 1:  # one item (every /recommend): the link's plain call
                    results = [await link.answer(pending[0].query)]
                else:
                    results = await link.answer_many([walk.query for walk in pending])
            except Exception as exc:  # a link's fault must never fail the request
                results = _failed(link, pending, exc)
            still: list[_Walk] = []
            for walk, result in zip(pending, results, strict=True):
                self._record(name, result, walk.reasons)
                if isinstance(result, Pass):
                    walk.passed(name, result)
                    still.append(walk)
                else:
                    walk.answer = self._settle(name, link, walk.query, result, walk.fallback, start)
            if not still:
                return [walk.answer for walk in walks]  # type: ignore[misc]  # all answered
            pending = still
        unanswered: _Walk | None = None
        for walk in pending:  # last resort: a tentative answer, flagged fallback
            if walk.tentative is None:
                unanswered = unanswered or walk
                continue
            name, guess = walk.tentative
            walk.answer = self._settle(name, self.links[name], walk.query, guess, True, start)
        if unanswered is not None:
            raise self._unavailable(config, unanswered.reasons)
        return [walk.answer for walk in walks]  # type: ignore[misc]  # all answered

    async def aclose(self) -> None:
        for link in self.links.values():
            try:
                await link.aclose()
            except Exception:
                log.exception("closing link %s failed", link.name)


class _Walk:
    """One item's way down the chain: its query, what the links said so far, its answer."""

    __slots__ = ("answer", "fallback", "query", "reasons", "tentative")

    def __init__(self, query: Query) -> None:
        self.query = query
        self.answer: Recommendation | None = None
        self.fallback = False  # a link failed (rather than declined) before the one that answered
        self.reasons: list[str] = []  # "link: reason" of every pass, for the 503's message
        self.tentative: tuple[str, Answer] | None = None  # the first pass's tentative answer

    def passed(self, name: str, result: Pass) -> None:
        self.fallback = self.fallback or result.failed
        if self.tentative is None and result.tentative is not None:
            self.tentative = (name, result.tentative)


def _failed(link: Link, walks: list[_Walk], exc: Exception) -> list[Answer | Pass]:
    """What a link that raised gives every item it was asked: an ``error`` pass."""
    what = walks[0].query.prompt_id if len(walks) == 1 else f"a batch of {len(walks)}"
    log.exception("link %s raised on %s", link.name, what)
    failed = Pass(reason="error", failed=True, detail=f"{type(exc).__name__}: {exc}")
    return [failed] * len(walks)


def _stamped(answer: Answer, source: str, model: str) -> Answer:
    return Answer(
        action=answer.action,
        confidence=answer.confidence,
        rationale=answer.rationale,
        source=source,
        model=model,
    )
