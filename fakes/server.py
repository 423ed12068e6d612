"""What every fake LLM server shares: answer function, faults, latency and call counters.

A fake is a FastAPI app served on loopback (:class:`~fakes.loopback.LoopbackServer`).
Subclasses (:class:`~fakes.anthropic.FakeAnthropic`, :class:`~fakes.openai.FakeOpenAI`) add
the routes and shapes of one wire protocol; this module knows nothing about either. Tests read
the counters from their own thread while the server thread writes them, so every counter goes
through one lock.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
from abc import abstractmethod
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

from starlette.requests import Request
from starlette.responses import JSONResponse, Response

from fakes.answers import DEFAULT_ANSWER, GARBAGE_ANSWER, AnswerFn
from fakes.faults import (
    DEFAULT_RANDOM_KINDS,
    STATUS_FAULTS,
    DropConnection,
    FaultPlan,
    check_kinds,
)
from fakes.loopback import LoopbackServer

log = logging.getLogger(__name__)


class FakeLLMServer(LoopbackServer):
    """Base of the fakes: lifecycle, answer function, faults, latency and counters.

    Use as a context manager (``with FakeX(...) as fake:``) or call :meth:`start` / :meth:`stop`
    (from :class:`~fakes.loopback.LoopbackServer`).
    ``answer``, ``latency``, ``hang``, ``retry_after`` and ``should_retry`` are plain attributes
    that a test may change while the server runs; faults change through :attr:`faults` or
    :meth:`set_faults`.
    """

    def __init__(
        self,
        answer: str | AnswerFn = DEFAULT_ANSWER,
        *,
        latency: float = 0.0,  # [s] added before every response that passed validation
        faults: Iterable[str] = (),  # schedule, one entry consumed per call
        fault_rate: float = 0.0,  # probability of a fault once the schedule is empty
        fault_kinds: Sequence[str] = DEFAULT_RANDOM_KINDS,  # what fault_rate picks among
        seed: int = 0,  # seeds the fault_rate coin
        hang: float = 5.0,  # [s] a "timeout" fault sleeps this long before answering
        retry_after: float | None = 0.01,  # [s] `retry-after` on 429/529/503; None: no header
        should_retry: bool | None = None,  # sets `x-should-retry` on error responses
        api_key: str | None = None,  # exact key to require; None accepts any non-empty key
        garbage: str = GARBAGE_ANSWER,  # the text of a "garbage" fault (no decision line)
        host: str = "127.0.0.1",
    ) -> None:
        super().__init__(host)
        self.answer = answer
        self.garbage = garbage
        self.latency = latency
        self.hang = hang
        self.retry_after = retry_after
        self.should_retry = should_retry
        self.api_key = api_key
        self._lock = threading.Lock()
        self._plan = FaultPlan(faults, fault_rate, fault_kinds, seed)
        self._reset_counters()

    # ----------------------------------------------------------------- counters

    def _reset_counters(self) -> None:
        self._calls = 0
        self._ok_calls = 0
        self._requests: list[Any] = []
        self._outcomes: list[str] = []
        self._errors: list[Exception] = []
        self._in_flight = 0
        self._max_in_flight = 0
        self._usage: dict[str, int] = dict.fromkeys(self._usage_keys(), 0)

    @abstractmethod
    def _usage_keys(self) -> tuple[str, ...]: ...

    def reset(self) -> None:
        """Zero every counter (the fault plan and any cache stay as they are)."""
        with self._lock:
            self._reset_counters()

    @property
    def calls(self) -> int:
        """Completion calls received, faulted and rejected ones included."""
        with self._lock:
            return self._calls

    @property
    def ok_calls(self) -> int:
        """Completion calls answered 200 with a completion (``garbage`` included)."""
        with self._lock:
            return self._ok_calls

    @property
    def requests(self) -> list[Any]:
        """JSON bodies of the completion calls, in arrival order (a copy)."""
        with self._lock:
            return list(self._requests)

    @property
    def outcomes(self) -> list[str]:
        """What each call got, in the order answered: a fault kind, ``"ok"``, ``"401"``, ``"400"``,
        ``"error"`` (the answer function raised) or ``"abandoned"`` (the caller hung up during
        ``latency``: not answered, not counted in ``ok_calls`` or ``usage``)."""
        with self._lock:
            return list(self._outcomes)

    @property
    def errors(self) -> list[Exception]:
        """Exceptions the answer function raised (each answered as a 500, outcome ``"error"``)."""
        with self._lock:
            return list(self._errors)

    @property
    def in_flight(self) -> int:
        with self._lock:
            return self._in_flight

    @property
    def max_in_flight(self) -> int:
        """Most completion calls the server was handling at once."""
        with self._lock:
            return self._max_in_flight

    @property
    def usage(self) -> dict[str, int]:
        """Token totals over successful responses (a copy)."""
        with self._lock:
            return dict(self._usage)

    def _add_usage(self, usage: dict[str, Any]) -> None:
        with self._lock:
            for key in self._usage:
                self._usage[key] += int(usage.get(key) or 0)

    def _record_call(self, body: Any) -> int:
        """Count a received completion call; returns its 1-based number."""
        with self._lock:
            self._calls += 1
            self._requests.append(body)
            return self._calls

    def _record_outcome(self, outcome: str, *, ok: bool = False) -> None:
        """Log what a call got; ``ok`` counts it as answered 200 with a completion."""
        with self._lock:
            self._outcomes.append(outcome)
            if ok:
                self._ok_calls += 1

    @contextlib.contextmanager
    def _tracking(self) -> Iterator[None]:
        with self._lock:
            self._in_flight += 1
            self._max_in_flight = max(self._max_in_flight, self._in_flight)
        try:
            yield
        finally:
            with self._lock:
                self._in_flight -= 1

    # ------------------------------------------------------------------- faults

    @property
    def faults(self) -> list[str]:
        """The fault schedule still to be consumed (a copy); assign a list to replace it."""
        with self._lock:
            return list(self._plan.schedule)

    @faults.setter
    def faults(self, schedule: Iterable[str]) -> None:
        checked = check_kinds(schedule)
        with self._lock:
            self._plan.schedule = deque(checked)

    def set_faults(
        self,
        schedule: Iterable[str] | None = None,
        *,
        rate: float | None = None,
        kinds: Sequence[str] | None = None,
        seed: int | None = None,
    ) -> None:
        """Replace the fault plan; an argument left ``None`` keeps its current value.

        A new ``seed`` (or ``rate``/``kinds``) restarts the coin from that seed, so a test
        that sets the same plan twice sees the same faults.
        """
        with self._lock:
            old = self._plan
            self._plan = FaultPlan(
                old.schedule if schedule is None else schedule,
                old.rate if rate is None else rate,
                old.kinds if kinds is None else kinds,
                old.seed if seed is None else seed,
            )

    def _next_fault(self) -> str:
        with self._lock:
            return self._plan.next()

    # ------------------------------------------------------------------ answers

    def _answer_text(self, system_text: str, user_text: str, *, garbage: bool = False) -> str:
        if garbage:
            return self.garbage
        answer = self.answer
        text = answer(system_text, user_text) if callable(answer) else answer
        if not isinstance(text, str):
            raise TypeError(f"answer function must return str, got {type(text).__name__}")
        return text

    def _error_headers(self, status: int) -> dict[str, str]:
        headers: dict[str, str] = {}
        if status in (429, 503, 529) and self.retry_after is not None:
            value = self.retry_after
            headers["retry-after"] = str(int(value)) if float(value).is_integer() else str(value)
        if self.should_retry is not None:
            headers["x-should-retry"] = "true" if self.should_retry else "false"
        return headers

    # -------------------------------------------------------- completion calls

    @abstractmethod
    def _reject(self, request: Request, body: Any) -> tuple[str, Response] | None:
        """``(outcome, error response)`` for a call that fails auth or validation, else None."""
        ...

    @abstractmethod
    def _fault_response(self, kind: str) -> Response:
        """The error response of a status fault (``"429"``, ``"500"``, ``"503"``, ``"529"``)."""
        ...

    @abstractmethod
    def _complete(self, body: dict[str, Any], *, garbage: bool) -> tuple[dict[str, Any], dict]:
        """``(response JSON, usage to add to the totals)`` for a validated request."""
        ...

    def _success_headers(self, number: int) -> dict[str, str]:
        return {}

    async def _handle_completion(self, request: Request) -> Response:
        """One completion call: count, validate, draw a fault, wait, then answer or fail."""
        raw = await request.body()
        try:
            body: Any = json.loads(raw)
        except ValueError:
            body = raw.decode("utf-8", "replace")
        number = self._record_call(body)
        with self._tracking():
            rejected = self._reject(request, body)
            if rejected is not None:
                outcome, response = rejected
                self._record_outcome(outcome)
                return response
            kind = self._next_fault()
            await self._sleep(self.latency)
            if self.latency > 0 and await request.is_disconnected():
                # The caller went away while the model "thought" (killed, timed out): like a
                # provider that stops generating, nothing is answered and nothing billed.
                self._record_outcome("abandoned")
                return Response(status_code=499)
            if kind == "disconnect":
                self._record_outcome(kind)
                return DropConnection()
            if kind in STATUS_FAULTS:
                self._record_outcome(kind)
                return self._fault_response(kind)
            if kind == "timeout":
                await self._sleep(self.hang)
                if await request.is_disconnected():
                    self._record_outcome(kind)
                    return Response(status_code=499)  # nobody is listening any more
            try:
                payload, usage = self._complete(body, garbage=kind == "garbage")
            except Exception as exc:  # a broken answer function: say so, answer 500
                log.exception("fake %s server: answering call %d failed", self.provider, number)
                with self._lock:
                    self._errors.append(exc)
                self._record_outcome("error")
                return self._fault_response("500")
            self._add_usage(usage)
            self._record_outcome(kind, ok=True)
            return JSONResponse(payload, headers=self._success_headers(number))
