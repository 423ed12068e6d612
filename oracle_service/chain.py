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
        scene = analyse(observation)
        prompt = build_prompt(scene, observation.prompt)
        return Query(
            observation=observation,
            scene=scene,
            prompt=prompt,
            teacher_model=model,
            prompt_id=prompt_id(model, prompt),
            surrogate_min_confidence=config.surrogate_min_confidence,
        )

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
        or raise :class:`BackendUnavailable`."""
        start = time.perf_counter()
        # Read once: a concurrent swap does not affect this request.
        config = config if config is not None else self._config
        query = self._query(observation, config, self.teacher_model(config))
        fallback = False
        reasons: list[str] = []
        tentative: tuple[str, Answer] | None = None
        for name in config.chain:
            link = self.links[name]
            try:
                result = await link.answer(query)
            except Exception as exc:  # a link's fault must never fail the request
                log.exception("link %s raised on %s", name, query.prompt_id)
                result = Pass(reason="error", failed=True, detail=f"{type(exc).__name__}: {exc}")
            self._record(name, result, reasons)
            if isinstance(result, Pass):
                fallback = fallback or result.failed
                if tentative is None and result.tentative is not None:
                    tentative = (name, result.tentative)
                continue
            return self._settle(name, link, query, result, fallback, start)
        if tentative is not None:
            name, answer = tentative
            return self._settle(name, self.links[name], query, answer, True, start)
        raise self._unavailable(config, reasons)

    async def recommend_many(self, observations: list[Observation]) -> list[Recommendation]:
        """Answer a batch in order, link by link: each link gets every item that the links
        before it passed on, at once (:meth:`Link.answer_many`: one prediction for the whole
        batch on the surrogate, concurrent calls on an LLM). Each item still walks the chain in
        order, so it gets the answer it would get alone."""
        start = time.perf_counter()
        config = self._config
        model = self.teacher_model(config)
        queries = [self._query(o, config, model) for o in observations]
        out: list[Recommendation | None] = [None] * len(queries)
        fallback = [False] * len(queries)
        reasons: list[list[str]] = [[] for _ in queries]
        tentative: list[tuple[str, Answer] | None] = [None] * len(queries)
        pending = list(range(len(queries)))
        for name in config.chain:
            if not pending:
                break
            link = self.links[name]
            try:
                results = await link.answer_many([queries[i] for i in pending])
            except Exception as exc:  # a link's fault must never fail the request
                log.exception("link %s raised on a batch of %d", name, len(pending))
                failed = Pass(reason="error", failed=True, detail=f"{type(exc).__name__}: {exc}")
                results = [failed] * len(pending)
            still: list[int] = []
            for i, result in zip(pending, results, strict=True):
                self._record(name, result, reasons[i])
                if isinstance(result, Pass):
                    fallback[i] = fallback[i] or result.failed
                    if tentative[i] is None and result.tentative is not None:
                        tentative[i] = (name, result.tentative)
                    still.append(i)
                    continue
                out[i] = self._settle(name, link, queries[i], result, fallback[i], start)
            pending = still
        for i in pending:
            guess = tentative[i]
            if guess is not None:
                name, answer = guess
                out[i] = self._settle(name, self.links[name], queries[i], answer, True, start)
        pending = [i for i in pending if out[i] is None]
        if pending:
            raise self._unavailable(config, reasons[pending[0]])
        return out  # type: ignore[return-value]

    async def aclose(self) -> None:
        for link in self.links.values():
            try:
                await link.aclose()
            except Exception:
                log.exception("closing link %s failed", link.name)


def _stamped(answer: Answer, source: str, model: str) -> Answer:
    return Answer(
        action=answer.action,
        confidence=answer.confidence,
        rationale=answer.rationale,
        source=source,
        model=model,
    )
