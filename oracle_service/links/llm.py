"""What the LLM links (``claude``, ``openai``) share: single-flight, limits, retries, budget.

For one query a link

1. joins the call already in flight for the same prompt id, if any (single-flight: 32
   identical concurrent observations make one LLM call; with ``ORACLE_STORE``, across every
   replica: :mod:`oracle_service.store.flight`);
2. otherwise, for each attempt: waits for a slot among ``ORACLE_LLM_CONCURRENCY``, reserves the
   call's worst case in the budget ledger (the link passes with ``budget`` when it does not
   fit, with ``storage`` when the ledger's disk is full or its store unreachable), sends the
   request with a timeout, settles the real cost;
3. retries 429 / 529 / 5xx / timeouts with exponential backoff, honouring ``retry-after``;
4. parses ``Final decision: <action>``; an unparsable answer is asked once more with a reminder
   of the format (a second turn of the same conversation), then the link passes;
5. appends every answer it parsed to the distillation log.

Nothing here raises into the chain: every fault becomes a :class:`Pass` with ``failed=True``,
so the next link answers and the response says ``fallback: true``.
"""

from __future__ import annotations

import asyncio
import email.utils
import logging
import time
from abc import abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from oracle_service.budget import Ledger, Price, Usage
from oracle_service.contract.schemas import ACTION_NAMES, LinkStatus
from oracle_service.distill import DistillationLog, LogRecord, TokenUsage
from oracle_service.domain.parsing import extract_rationale, parse_action
from oracle_service.domain.prompts import prompt_id
from oracle_service.errors import (
    LLMError,
    LLMRateLimited,
    LLMTimeout,
    StorageFull,
    StoreUnavailable,
    UnparsableAnswer,
)
from oracle_service.links.base import Answer, Link, Pass, Query

if TYPE_CHECKING:
    from oracle_service.store.flight import Flights

log = logging.getLogger(__name__)

REMINDER = (
    "Your answer did not end with a decision in the required format. Reply with exactly one "
    "line:\nFinal decision: <one of IDLE, SLOWER, FASTER, LANE_LEFT, LANE_RIGHT>"
)
MAX_RETRY_WAIT = 30.0  # [s] cap on a provider's retry-after


@dataclass(frozen=True, slots=True)
class Completion:
    text: str
    usage: Usage
    request_id: str = ""
    stop_reason: str = ""


@dataclass(frozen=True, slots=True)
class LLMOptions:
    max_tokens: int = 300  # output tokens; the reasoning comes before the decision line
    timeout: float = 30.0  # [s] per attempt
    retries: int = 3  # attempts after the first, on retryable faults
    backoff: float = 0.5  # [s] first wait between attempts, doubled each time


def retry_after_seconds(headers: Any) -> float | None:
    """``retry-after-ms`` or ``retry-after`` (seconds or an HTTP date), as the providers send."""
    if headers is None:
        return None
    value = headers.get("retry-after-ms")
    if value is not None:
        try:
            return max(float(value) / 1000.0, 0.0)
        except ValueError:
            pass
    value = headers.get("retry-after")
    if value is None:
        return None
    try:
        return max(float(value), 0.0)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        return max(when.timestamp() - time.time(), 0.0)


class LLMLink(Link):
    """A teacher link backed by an LLM behind an official SDK."""

    teacher = True
    waits_on_io = True

    def __init__(
        self,
        *,
        model_name: str,
        price: Price,
        ledger: Ledger | None,
        limiter: asyncio.Semaphore,
        options: LLMOptions,
        api_key: str | None = None,
        base_url: str | None = None,
        distill: DistillationLog | None = None,
        flights: Flights | None = None,
    ) -> None:
        self.api_key = api_key
        self.base_url = base_url
        self._client: Any = None  # the SDK client, made on first use
        self.model_name = model_name
        self.price = price
        self.ledger = ledger
        self.limiter = limiter
        self.options = options
        self.distill = distill
        self.flights = flights  # single-flight across the replicas of a shared store
        self._inflight: dict[str, asyncio.Future[Answer | Pass]] = {}
        self.shared_calls = 0  # queries that joined a call already in flight

    # -- what a provider implements ------------------------------------------------------------
    @property
    @abstractmethod
    def why_unavailable(self) -> str | None:
        """None when configured; otherwise what to set."""

    @abstractmethod
    async def request(self, system: str, messages: list[dict[str, str]]) -> Completion:
        """One request; raises LLMTimeout / LLMRateLimited / LLMError / LLMRejected."""

    @abstractmethod
    def client(self) -> Any:
        """The SDK's client, made (and the SDK imported) on first use."""

    async def warm(self) -> None:
        """Import the SDK and make the client in a thread, when the link is configured: the
        first call would otherwise hold the event loop for the import (a second or more on a
        busy machine), every request waiting and, with ``ORACLE_STORE``, a label job's lease
        left unrenewed."""
        if not self.available:
            return
        try:
            await asyncio.to_thread(self.client)
        except Exception as exc:  # the SDK missing or broken: its calls say so, as before
            log.warning("link %s: its SDK could not be loaded: %s", self.model, exc)

    async def aclose(self) -> None:
        if self._client is not None:
            await self._client.close()

    # -- Link -------------------------------------------------------------------------------------
    @property
    def available(self) -> bool:
        return self.why_unavailable is None

    def status(self) -> LinkStatus:
        why = self.why_unavailable
        if why is not None:
            return LinkStatus(available=False, detail=why)
        return LinkStatus(
            available=True, detail=f"{self.model}, up to {self.options.max_tokens} tokens"
        )

    async def answer(self, query: Query) -> Answer | Pass:
        why = self.why_unavailable
        if why is not None:
            return Pass(reason="unavailable", failed=True, detail=why)
        key = f"{self.model}|{query.prompt_id}"
        joined = self._inflight.get(key)
        if joined is not None:
            self.shared_calls += 1
            return await asyncio.shield(joined)
        future: asyncio.Future[Answer | Pass] = asyncio.get_running_loop().create_future()
        self._inflight[key] = future
        try:
            if self.flights is not None:
                result = await self.flights.run(key, lambda: self._ask(query))
            else:
                result = await self._ask(query)
        except asyncio.CancelledError:
            future.set_result(Pass(reason="cancelled", failed=True))
            raise
        except Exception as exc:  # a bug here must not hang the joiners or fail the request
            log.exception("%s failed on %s", self.name, query.prompt_id)
            result = Pass(reason="error", failed=True, detail=f"{type(exc).__name__}: {exc}")
        finally:
            self._inflight.pop(key, None)
        if not future.done():
            future.set_result(result)
        return result

    async def _ask(self, query: Query) -> Answer | Pass:
        system = query.prompt.system
        messages = [{"role": "user", "content": query.prompt.user}]
        for turn in range(2):
            outcome = await self._complete(system, messages)
            if isinstance(outcome, Pass):
                return outcome
            try:
                return self.answer_of(query, outcome)
            except UnparsableAnswer as exc:
                log.info("%s answer unparsable (turn %d): %s", self.name, turn + 1, exc)
                if turn == 0:
                    messages = [
                        *messages,
                        {"role": "assistant", "content": outcome.text or "(no answer)"},
                        {"role": "user", "content": REMINDER},
                    ]
                    continue
                return Pass(reason="unparsable", failed=True, detail=str(exc))
        return Pass(reason="unparsable", failed=True)  # not reached

    async def _complete(self, system: str, messages: list[dict[str, str]]) -> Completion | Pass:
        opts = self.options
        size = len(system.encode()) + sum(len(m["content"].encode()) for m in messages)
        worst = self.price.worst_case(size, opts.max_tokens)
        wait = opts.backoff
        last = "no attempt"
        for attempt in range(opts.retries + 1):
            # Reserve once a concurrency slot is held, right before the request goes out: a
            # call waiting for a slot has cost nothing yet (and, if its process dies or it is
            # cancelled there, it must not be counted as maybe billed).
            async with self.limiter:
                ledger, reservation = self.ledger, None
                if ledger is not None:
                    try:
                        reservation = await ledger.reserve(worst)
                    except (StorageFull, StoreUnavailable) as exc:  # no record, no call
                        return Pass(reason="storage", failed=True, detail=str(exc))
                    if reservation is None:
                        return Pass(reason="budget", failed=True, detail="the LLM budget is spent")
                try:
                    completion = await self.request(system, messages)
                except LLMTimeout as exc:
                    last = f"timeout: {exc}"
                    if ledger is not None and reservation is not None:  # maybe billed: count it
                        await ledger.settle(reservation, 0.0, uncertain=True)
                except LLMError as exc:
                    last = f"{type(exc).__name__}: {exc}"
                    if ledger is not None and reservation is not None:
                        await ledger.settle(reservation, 0.0)
                    if not exc.retryable:
                        log.error("%s refused the request: %s", self.name, exc)
                        return Pass(reason="rejected", failed=True, detail=last)
                    if isinstance(exc, LLMRateLimited) and exc.retry_after is not None:
                        wait = max(wait, min(exc.retry_after, MAX_RETRY_WAIT))
                except BaseException:
                    if ledger is not None and reservation is not None:  # cancelled: the worst
                        await ledger.settle(reservation, 0.0, uncertain=True)
                    raise
                else:
                    if ledger is not None and reservation is not None:
                        cost = self.price.cost(completion.usage)
                        await ledger.settle(reservation, cost, completion.usage)
                    return completion
            if attempt < opts.retries:
                log.info(
                    "%s attempt %d failed (%s); retry in %.2fs", self.name, attempt + 1, last, wait
                )
                await asyncio.sleep(wait)
                wait = min(wait * 2, MAX_RETRY_WAIT)
        return Pass(reason="error", failed=True, detail=last)

    def answer_of(self, query: Query, completion: Completion, discount: float = 1.0) -> Answer:
        """The answer a completion gives (written to the distillation log with its cost, at
        ``discount`` of the list price); raises ``UnparsableAnswer`` when its text names no
        action in the required format."""
        action = parse_action(completion.text)
        rationale = extract_rationale(completion.text)
        answer = Answer(action=action, confidence=1.0, rationale=rationale, model=self.model)
        self._log(query, answer, completion, discount)
        return answer

    def _log(
        self, query: Query, answer: Answer, completion: Completion, discount: float = 1.0
    ) -> None:
        if self.distill is None:
            return
        usage = completion.usage
        try:
            record = LogRecord(
                prompt_id=prompt_id(self.model, query.prompt),
                model=self.model,
                variant=query.observation.prompt,
                observation=query.observation,
                action=int(answer.action),
                label=ACTION_NAMES[answer.action],
                rationale=answer.rationale,
                usage=TokenUsage(
                    input_tokens=usage.input_tokens,
                    output_tokens=usage.output_tokens,
                    cache_write_tokens=usage.cache_write_tokens,
                    cache_read_tokens=usage.cache_read_tokens,
                ),
                cost_usd=self.price.cost(usage, discount),
            )
        except ValidationError as exc:  # a line the readers would skip: the answer still counts
            log.error("an answer of %s is not logged to the distillation log: %s", self.name, exc)
            return
        self.distill.append(record)
