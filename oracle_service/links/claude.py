"""The ``claude`` link: Anthropic's Messages API through the official async SDK.

A small ``max_tokens``, and the static part of the prompt (basic info, task, rules) as a system
block marked ``cache_control: ephemeral`` so that Anthropic serves it from its prompt cache
after the first call: every later call pays the cache-read rate for it.

No ``temperature``: the thesis asked for 0, but the Messages API version that the 2.x SDK sends
(2026-10-21) refuses every sampling parameter with a 400, and the SDK no longer accepts them.
Repeatability comes from the answer cache instead: one prompt, one answer, asked once.
``ANTHROPIC_BASE_URL`` and ``ANTHROPIC_API_KEY`` are honoured as the SDK does. The SDK's own
retries are off (``max_retries=0``): :mod:`oracle_service.links.llm` retries, so that every
request that reaches the provider passes through the budget ledger.

The link also labels through Anthropic's Message Batches API (:meth:`ClaudeLink.label_batch`,
half price, answered within a day): one batch per ``/label`` job in ``"mode": "batch"``, each
distinct prompt once (``custom_id`` = the prompt id's hex), the protocol of
:mod:`oracle_service.links.batch`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from oracle_service.budget import Reservation, Usage
from oracle_service.contract.schemas import Observation
from oracle_service.errors import (
    ConfigError,
    LLMError,
    LLMRateLimited,
    LLMRejected,
    LLMTimeout,
    UnparsableAnswer,
)
from oracle_service.links.base import Answer, Query
from oracle_service.links.batch import BatchLabeler, BatchSink
from oracle_service.links.llm import Completion, LLMLink, retry_after_seconds

if TYPE_CHECKING:
    from oracle_service.cache import AnswerCache

log = logging.getLogger(__name__)

BATCH_DISCOUNT = 0.5  # the Message Batches API's price, relative to the Messages API

#: distinct prompt (custom_id) -> the caller's items that asked it, and the query sent
_Waiting = dict[str, tuple[list[int], Query]]


class ClaudeLink(LLMLink, BatchLabeler):
    name = "claude"

    @property
    def model(self) -> str:
        return f"claude:{self.model_name}"

    @property
    def why_unavailable(self) -> str | None:
        if not self.api_key:
            return "ANTHROPIC_API_KEY is not set"
        return None

    def client(self) -> Any:
        if self._client is None:
            import anthropic  # lazily: the service starts fast and without it when unused

            self._client = anthropic.AsyncAnthropic(
                api_key=self.api_key,
                base_url=self.base_url,
                max_retries=0,
                timeout=self.options.timeout,
            )
        return self._client

    def request_params(self, system: str, messages: list[dict[str, str]]) -> dict[str, Any]:
        """The Messages API parameters (shared with the Message Batches API)."""
        return {
            "model": self.model_name,
            "max_tokens": self.options.max_tokens,
            "system": [{"type": "text", "text": system, "cache_control": {"type": "ephemeral"}}],
            "messages": messages,
        }

    async def request(self, system: str, messages: list[dict[str, str]]) -> Completion:
        import anthropic

        try:
            message = await self.client().messages.create(**self.request_params(system, messages))
        except anthropic.APITimeoutError as exc:
            raise LLMTimeout(str(exc)) from exc
        except anthropic.APIStatusError as exc:
            raise _status_error(exc) from exc
        except anthropic.APIConnectionError as exc:
            raise LLMError(f"connection failed: {exc}") from exc
        return completion_of(message)

    # -- BatchLabeler ---------------------------------------------------------------------------
    async def label_batch(
        self,
        items: Sequence[tuple[int, Observation]],
        sink: BatchSink,
        *,
        cache: AnswerCache | None,
        poll_interval: float,
    ) -> None:
        why = self.why_unavailable
        if why is not None:
            raise ConfigError(f"the claude link cannot answer: {why}")
        waiting = await self._uncached(items, sink, cache)
        if not waiting:
            return
        batch_id, reservation = sink.batch_id, None
        if batch_id is None:
            sent = await self._send(waiting, sink)
            if sent is None:
                return
            batch_id, reservation = sent
        try:
            while True:
                batch = await self.client().messages.batches.retrieve(batch_id)
                if batch.processing_status == "ended":
                    break
                await asyncio.sleep(poll_interval)
        except BaseException:
            # Shutting down, or a poll that failed, with the batch still running: the job
            # resumes (at the next start, or on request) and charges the real cost then, so this
            # process's reservation must not linger and count the batch twice.
            if reservation is not None and self.ledger is not None:
                await self.ledger.release(reservation)
            raise
        usage, answered = await self._collect(batch_id, waiting, sink, cache)
        if self.ledger is not None:
            cost = self.price.cost(usage, BATCH_DISCOUNT)
            if reservation is not None:
                await self.ledger.settle(reservation, cost, usage, calls=answered)
            else:  # the reservation went with the process that sent the batch
                await self.ledger.charge(cost, usage, calls=answered)

    async def _uncached(
        self, items: Sequence[tuple[int, Observation]], sink: BatchSink, cache: AnswerCache | None
    ) -> _Waiting:
        """Report the items the cache answers; the others, grouped by distinct prompt."""
        waiting: _Waiting = {}
        hits: list[tuple[int, Answer]] = []
        queries = [Query.of(observation, self.model) for _, observation in items]
        found: list[Answer | None] = [None] * len(queries)
        if cache is not None:  # one round trip for the batch
            found = await cache.aget_many([query.prompt_id for query in queries])
        for (key, _), query, cached in zip(items, queries, found, strict=True):
            if cached is not None:
                hits.append((key, dataclasses.replace(cached, source="cache")))
                continue
            waiting.setdefault(query.prompt_id.removeprefix("sha256:"), ([], query))[0].append(key)
        if hits:
            await sink.done(hits)
        return waiting

    async def _send(
        self, waiting: _Waiting, sink: BatchSink
    ) -> tuple[str, Reservation | None] | None:
        """Reserve the batch's worst case and send it; None when the budget cannot cover it."""
        requests = []
        worst = 0.0
        for custom_id, (_, query) in waiting.items():
            prompt = query.prompt
            messages = [{"role": "user", "content": prompt.user}]
            params = self.request_params(prompt.system, messages)
            requests.append({"custom_id": custom_id, "params": params})
            size = len(prompt.system.encode()) + len(prompt.user.encode())
            worst += self.price.worst_case(size, self.options.max_tokens, BATCH_DISCOUNT)
        reservation = None
        if self.ledger is not None:
            reservation = await self.ledger.reserve(worst, calls=len(requests))
            if reservation is None:
                reason = "the LLM budget cannot cover the batch"
                await sink.failed([(key, reason) for keys, _ in waiting.values() for key in keys])
                return None
        try:
            batch = await self.client().messages.batches.create(requests=requests)
        except BaseException:
            if reservation is not None and self.ledger is not None:
                await self.ledger.release(reservation)
            raise
        log.info("message batch %s with %d prompts", batch.id, len(requests))
        try:
            await sink.sent(batch.id)
        except BaseException:  # the batch runs (and bills) whether or not we remember it
            log.error(
                "message batch %s was sent but its id could not be stored with the job: "
                "poll or cancel it by that id (a resumed job would send a new batch)",
                batch.id,
            )
            if reservation is not None and self.ledger is not None:
                await self.ledger.settle(reservation, 0.0, uncertain=True)
            raise
        return batch.id, reservation

    async def _collect(
        self, batch_id: str, waiting: _Waiting, sink: BatchSink, cache: AnswerCache | None
    ) -> tuple[Usage, int]:
        """Read an ended batch's results into the sink, the cache and the distillation log;
        the usage they report and how many prompts were answered."""
        usage = Usage()
        answered = 0
        async for item in await self.client().messages.batches.results(batch_id):
            entry = waiting.pop(item.custom_id, None)
            if entry is None:
                continue  # an item done before a restart
            keys, query = entry
            result = item.result
            if result.type != "succeeded":
                await sink.failed([(key, f"batch result {result.type}") for key in keys])
                continue
            completion = completion_of(result.message)
            usage = usage + completion.usage
            answered += 1
            try:
                answer = dataclasses.replace(
                    self.answer_of(query, completion, BATCH_DISCOUNT), source="claude"
                )
            except UnparsableAnswer as exc:
                await sink.failed([(key, str(exc)) for key in keys])
                continue
            if cache is not None:
                cache.set(query.prompt_id, answer)
            await sink.done([(key, answer) for key in keys])
        missing = [key for keys, _ in waiting.values() for key in keys]
        if missing:  # asked but absent from the results
            await sink.failed([(key, "no result in the message batch") for key in missing])
        return usage, answered


def completion_of(message: Any) -> Completion:
    """A Messages API ``Message`` (SDK object) → text and usage."""
    text = "".join(getattr(block, "text", "") for block in message.content if block.type == "text")
    u = message.usage
    usage = Usage(
        input_tokens=u.input_tokens or 0,
        output_tokens=u.output_tokens or 0,
        cache_write_tokens=getattr(u, "cache_creation_input_tokens", None) or 0,
        cache_read_tokens=getattr(u, "cache_read_input_tokens", None) or 0,
    )
    return Completion(
        text=text, usage=usage, request_id=message.id, stop_reason=message.stop_reason or ""
    )


def _status_error(exc: Any) -> LLMError:
    status = exc.status_code
    retry_after = retry_after_seconds(getattr(exc.response, "headers", None))
    message = f"HTTP {status}: {exc.message}"
    if status in (429, 529):  # rate limited / overloaded
        return LLMRateLimited(message, retry_after=retry_after)
    if status >= 500 or status in (408, 409):
        return LLMError(message)
    return LLMRejected(message)
