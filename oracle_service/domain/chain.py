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

Prompts are built only where a key is needed. Each link says what it reads of a query
(:attr:`Link.reads <oracle_service.links.base.Link.reads>`) and the chain derives that for
the items it hands the link, step by step over the batch; the prompt text and its id are made
for the items that a cache or an LLM reads and for a teacher's answers that go to the cache.
An item the surrogate answers before any of those has ``prompt_id`` null: its prompt would cost
more than the surrogate's whole answer.

Last resort. When every link passes, a link that passed with a ``tentative`` answer (the
surrogate below its threshold) answers after all, flagged ``fallback``: a guess the model was
not sure of is worth more to a trainer than no answer. Without one the request fails (503).

Asynchronous mode (``ChainConfig.mode == "async"``). An item that reaches an available LLM link
is not sent to it on the request's path: it is offered to the
:class:`~oracle_service.teacher.protocol.TeacherQueue` (which asks the LLM in the background and
writes its answer to the cache) and answered at once by a stand-in: the surrogate's tentative
guess when it had one, else the heuristic's answer, flagged ``deferred`` (not ``fallback``:
nothing failed). Stand-in answers are not cached: the teacher's own answer will be.

Unsafe actions. Every recommendation, whichever link gave it (the cache's, a stand-in's, a
fallback's included), names the actions that the scene analysis of
:mod:`oracle_service.domain.heuristic.safety` finds unsafe in the item's scene. It is computed where
the recommendation is built, never stored in the cache: it is a function of the scene, not of
the answerer. Items whose scene no link built (the surrogate's answers) are analysed together
from their observations' rows (:meth:`Query.derive_unsafe
<oracle_service.links.base.Query.derive_unsafe>`), with the same names.

Held answers. A stacked batch (the batch route's) whose chain starts with the surrogate is
answered by it at once (:meth:`AnswerChain.answer_batch`, :meth:`Link.answer_stacked
<oracle_service.links.base.Link.answer_stacked>`): the highway items it answers stay arrays until
the response is written (:mod:`oracle_service.domain.batch_answers`), with no query, answer or
recommendation object each; only the others walk the chain.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal

from oracle_service.cache import AnswerCache
from oracle_service.contract.schemas import (
    ACTION_NAMES,
    LINK_NAMES,
    Action,
    ActionName,
    Observation,
    Recommendation,
)
from oracle_service.domain.batch_answers import BatchAnswers, Held, recommendation
from oracle_service.domain.prompts import Prompt, build_prompt, prompt_id
from oracle_service.domain.scene import analyse
from oracle_service.domain.stacked import Stacked
from oracle_service.errors import BackendUnavailable, ConfigError
from oracle_service.links.base import VECTOR_MIN, Answer, Link, Pass, Query
from oracle_service.metrics import Metrics

if TYPE_CHECKING:
    from oracle_service.teacher import TeacherQueue

log = logging.getLogger(__name__)

ChainMode = Literal["sync", "async"]
CHAIN_MODES: tuple[str, ...] = ("sync", "async")
FALLBACK_MODEL = "heuristic"  # cache key model when a chain names no teacher at all


@dataclass(frozen=True, slots=True)
class ChainConfig:
    chain: tuple[str, ...]
    surrogate_min_confidence: float = 0.9
    #: ``sync``: an LLM link is asked while the request waits. ``async``: it is asked in the
    #: background and a stand-in answers at once (see the module docstring).
    mode: ChainMode = "sync"

    def __post_init__(self) -> None:
        if self.mode not in CHAIN_MODES:
            raise ConfigError(f"unknown chain mode {self.mode!r}; known: {', '.join(CHAIN_MODES)}")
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
        queue: TeacherQueue | None = None,
    ) -> None:
        missing = [name for name in LINK_NAMES if name not in links]
        if missing:
            raise ConfigError(f"no link object for {missing}")
        self.links = links
        self.metrics = metrics
        self.cache = cache
        self.queue = queue  # None: the async mode answers as the sync one
        self._config = config
        # Answers given since the start, by source, and those of them that were stand-ins.
        self.answer_counts: Counter[str] = Counter()
        self.deferred_counts: Counter[str] = Counter()

    @property
    def config(self) -> ChainConfig:
        return self._config

    def synchronous(self, config: ChainConfig | None = None) -> ChainConfig:
        """``config`` (default: the current one) in sync mode: what label jobs use, since a
        label must be the teacher's own answer, never a stand-in."""
        config = config or self._config
        return config if config.mode == "sync" else replace(config, mode="sync")

    def store_teacher_answer(self, key: str, answer: Answer, source: str, model: str) -> None:
        """Write a teacher's answer under ``key`` (the teacher queue's store)."""
        if self.cache is not None:
            self.cache.set(key, _stamped(answer, source, model))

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

    def _record(self, name: str, result: Pass, reasons: list[str]) -> None:
        """Count one link's pass and say why (an answer is counted when it is settled)."""
        if name == "cache":
            self.metrics.cache_lookup(False)
        self.metrics.passes.labels(name, result.reason).inc()
        reasons.append(f"{name}: {result.reason}")

    def _settle(
        self,
        name: str,
        link: Link,
        answered: Sequence[tuple[_Walk, Answer]],
        start: float,
        *,
        fallback: bool | None = None,  # None: each walk's own flag
        deferred: bool = False,
    ) -> None:
        """Cache a teacher's answers under its own model and give each walk its
        recommendation (a ``deferred`` stand-in is not cached). They were answered together:
        one latency, counted once for the lot."""
        if link.teacher and not deferred and self.cache is not None:
            for walk, result in answered:
                query = walk.query
                same = link.model == query.teacher_model
                key = query.prompt_id if same else prompt_id(link.model, query.prompt)
                self.cache.set(key, _stamped(result, name, link.model))
        elapsed = time.perf_counter() - start
        flags = [walk.fallback if fallback is None else fallback for walk, _ in answered]
        failed = sum(flags)
        for flag, count in ((False, len(flags) - failed), (True, failed)):
            if count:
                self.metrics.answered_many(name, flag, elapsed, count)
        self.answer_counts[name] += len(answered)
        if deferred:
            self.deferred_counts[name] += len(answered)
            self.metrics.deferred.labels(name).inc(len(answered))
        latency_ms = elapsed * 1000.0
        for (walk, result), flag in zip(answered, flags, strict=True):
            query = walk.query
            walk.answer = _recommendation(
                {
                    "action": int(result.action),
                    "label": _LABELS[result.action],
                    "source": name,
                    "confidence": result.confidence,
                    "prompt_id": query.prompt_id_if_built,  # None: no cache needed the key
                    "latency_ms": latency_ms,
                    "rationale": result.rationale,
                    "fallback": flag,
                    "deferred": deferred,
                    "unsafe": query.unsafe,
                }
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
        self,
        observations: Sequence[Observation] | Stacked,
        config: ChainConfig | None = None,
    ) -> list[Recommendation]:
        """Answer a batch in order, link by link: each link gets every item that the links
        before it passed on, at once (:meth:`Link.answer_many`: one prediction for the whole
        batch on the surrogate, concurrent calls on an LLM). Each item still walks the chain in
        order, so it gets the answer it would get alone. Raises :class:`BackendUnavailable` when
        an item finds no answer (the first such item's reasons). ``observations`` may be
        :class:`~oracle_service.domain.stacked.Stacked` (the batch route's reader stacks its
        body): each query then reads its observation there, built only where a link reads it,
        and the surrogate's features and the unsafe analysis read the batch's arrays."""
        return (await self.answer_batch(observations, config)).recommendations()

    async def answer_batch(
        self,
        observations: Sequence[Observation] | Stacked,
        config: ChainConfig | None = None,
    ) -> BatchAnswers:
        """:meth:`recommend_many`'s answers as the batch route writes them. Where the chain's
        first link answers a stacked batch of at least :data:`VECTOR_MIN` at once
        (:meth:`Link.answer_stacked`: the surrogate), the highway items it answers are held as
        arrays (:class:`~oracle_service.domain.batch_answers.Held`: no query, answer or
        recommendation object each, their unsafe actions from the batch's analysis); every other
        item walks the chain, from the first link's pass on it, as in :meth:`recommend_many`."""
        start = time.perf_counter()
        # Read once: a concurrent swap does not affect this request.
        config = config if config is not None else self._config
        model = self.teacher_model(config)
        threshold = config.surrogate_min_confidence
        size = len(observations)
        held: Held | None = None
        first: list[Answer | Pass] | None = None  # the first link's results for the walks
        positions: Sequence[int] = range(size)
        if isinstance(observations, Stacked):
            stack = observations
            if size >= VECTOR_MIN:
                at_once = self._at_once(stack, config, start)
                if at_once is not None:
                    held, positions, first = at_once
            walks = [_Walk(Query(None, model, threshold, source=(stack, k))) for k in positions]
        else:
            walks = [_Walk(Query(o, model, threshold)) for o in observations]

        def answers() -> BatchAnswers:
            return BatchAnswers(size, held, positions, [walk.answer for walk in walks])  # type: ignore[misc]  # all answered

        if not walks:
            return answers()
        pending = walks
        queue = self.queue if config.mode == "async" else None
        for step, name in enumerate(config.chain):
            link = self.links[name]
            if queue is not None and link.waits_on_io and link.teacher and link.available:
                await self._defer(queue, name, pending, start)
                return answers()
            queries = [walk.query for walk in pending]
            if step == 0 and first is not None:  # given by answer_stacked already
                results = first
            else:
                Query.derive(queries, link.reads)  # what the link reads, step by step
                try:
                    if len(pending) == 1:  # one item (every /recommend): the link's plain call
                        results = [await link.answer(queries[0])]
                    else:
                        results = await link.answer_many(queries)
                except Exception as exc:  # a link's fault must never fail the request
                    results = _failed(link, pending, exc)
            still: list[_Walk] = []
            answered: list[tuple[_Walk, Answer]] = []
            for walk, result in zip(pending, results, strict=True):
                if isinstance(result, Pass):
                    self._record(name, result, walk.reasons)
                    walk.passed(name, result)
                    still.append(walk)
                else:
                    answered.append((walk, result))
            if name == "cache" and answered:
                self.metrics.cache_lookup(True, len(answered))
            # What settling reads, for all answers at once: their unsafe actions (from the
            # scene, or for scene-less highway items the batch's analysis) and, for a teacher's
            # answers that go to the cache, the prompt id.
            settled = [walk.query for walk, _ in answered]
            if link.teacher and self.cache is not None:
                Query.derive(settled, "prompt_id")
            Query.derive_unsafe(settled)
            if answered:
                self._settle(name, link, answered, start)
            if not still:
                return answers()
            pending = still
        # Last resort: a tentative answer, flagged fallback.
        guesses: dict[str, list[tuple[_Walk, Answer]]] = {}
        for walk in pending:
            if walk.tentative is not None:
                source, guess = walk.tentative
                guesses.setdefault(source, []).append((walk, guess))
        Query.derive_unsafe([walk.query for group in guesses.values() for walk, _ in group])
        for source, group in guesses.items():
            self._settle(source, self.links[source], group, start, fallback=True)
        unanswered = next((walk for walk in pending if walk.tentative is None), None)
        if unanswered is not None:
            raise self._unavailable(config, unanswered.reasons)
        return answers()

    def _at_once(
        self, stack: Stacked, config: ChainConfig, start: float
    ) -> tuple[Held, list[int], list[Answer | Pass]] | None:
        """The first link's answers to the whole of ``stack`` (:meth:`Link.answer_stacked`):
        the highway items it answers, held and settled (counted, their unsafe actions from the
        batch's arrays); the positions of the others, in order, and the link's result for each
        (a pass, or the answer to an item of another env, settled as the chain settles them).
        None where the link answers item by item, is a teacher (its answers are cached under
        their prompt ids), or raised (answer_many then says why, item by item)."""
        name = config.chain[0]
        link = self.links[name]
        if link.teacher:
            return None
        try:
            stacked = link.answer_stacked(stack, config.surrogate_min_confidence)
        except Exception:
            return None
        if stacked is None:
            return None
        import numpy as np

        from oracle_service.links.safety_arrays import unsafe_masks

        envs = stack.envs
        accepted = stacked.accepted
        positions, results = stacked.rest, stacked.results
        highway = np.array([envs[k] == "highway" for k in accepted.tolist()], dtype=bool)
        if not highway.all():  # the others walk on from their answers, in the batch's order
            pairs = [*zip(positions, results, strict=True)]
            pairs += [
                (int(accepted[j]), stacked.answer(j)) for j in np.flatnonzero(~highway).tolist()
            ]
            pairs.sort(key=lambda pair: pair[0])
            positions, results = [k for k, _ in pairs], [r for _, r in pairs]
        index = accepted[highway]
        part = stack if len(index) == len(stack) else stack.take(index.tolist())
        masks = unsafe_masks(part)
        elapsed = time.perf_counter() - start
        if len(index):
            self.metrics.answered_many(name, False, elapsed, len(index))
            self.answer_counts[name] += len(index)
        held = Held(
            name,
            index,
            stacked.actions[highway],
            stacked.confidences[highway],
            masks,
            elapsed * 1000.0,
        )
        return held, positions, results

    async def _defer(
        self, queue: TeacherQueue, name: str, walks: list[_Walk], start: float
    ) -> None:
        """Async mode at LLM link ``name``: queue every walk for it and answer each at once with
        its stand-in (the surrogate's tentative guess, else the heuristic's answer)."""
        need_heuristic = [walk for walk in walks if walk.tentative is None]
        if need_heuristic:
            heuristic = self.links["heuristic"]
            queries = [walk.query for walk in need_heuristic]
            guesses = (
                await heuristic.answer_many(queries)
                if len(queries) > 1
                else [await heuristic.answer(queries[0])]
            )
            for walk, guess in zip(need_heuristic, guesses, strict=True):
                if isinstance(guess, Answer):
                    walk.tentative = ("heuristic", guess)
        Query.derive_unsafe([walk.query for walk in walks])
        stand_ins: dict[str, list[tuple[_Walk, Answer]]] = {}
        for walk in walks:
            margin = walk.tentative[1].margin if walk.tentative is not None else None
            walk.query.detach()  # kept by the queue: no batch's arrays with it
            # Most uncertain first: a small surrogate margin; without one, all alike (FIFO).
            queue.offer(name, walk.query, 1.0 - margin if margin is not None else 0.0)
            if walk.tentative is None:  # pragma: no cover - the heuristic always answers
                raise self._unavailable(self._config, [*walk.reasons, "heuristic: no answer"])
            source, guess = walk.tentative
            stand_ins.setdefault(source, []).append((walk, guess))
        for source, answered in stand_ins.items():
            self._settle(source, self.links[source], answered, start, deferred=True)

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


_LABELS: dict[Action, ActionName] = dict(zip(Action, ACTION_NAMES, strict=True))
_recommendation = recommendation  # the name settling used (tests/oracle_service/test_settle.py)


def _stamped(answer: Answer, source: str, model: str) -> Answer:
    return Answer(
        action=answer.action,
        confidence=answer.confidence,
        rationale=answer.rationale,
        source=source,
        model=model,
    )
