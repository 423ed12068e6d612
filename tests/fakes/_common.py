"""What every fake LLM server shares: the loopback server thread, counters, faults, token counts.

A fake is a FastAPI app that :class:`FakeLLMServer` serves with uvicorn in a daemon thread on
``127.0.0.1`` and a free port. Subclasses (:mod:`tests.fakes.anthropic_server`,
:mod:`tests.fakes.openai_server`) add the routes of one wire protocol; this module knows nothing
about either. Tests read the counters from their own thread while the server thread writes them,
so every counter goes through one lock.

Token counts are deterministic: a text of ``n`` characters is ``ceil(n / 4)`` tokens
(:func:`count_tokens`), and an answer cut at ``max_tokens`` keeps its first ``4 * max_tokens``
characters.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import random
import socket
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Iterable, Iterator, Sequence
from types import TracebackType
from typing import Any, Self

import uvicorn
from fastapi import FastAPI
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.types import Receive, Scope, Send

log = logging.getLogger(__name__)

AnswerFn = Callable[[str, str], str]
"""``(system_text, user_text) -> answer text``."""

DEFAULT_ANSWER = "The lead vehicle is close.\nFinal decision: IDLE"
GARBAGE_ANSWER = "I think it depends."

FAULT_KINDS = frozenset({"ok", "429", "500", "503", "529", "timeout", "garbage", "disconnect"})
"""Fault names a schedule may hold; ``"ok"`` is a normal answer."""

STATUS_FAULTS = frozenset({"429", "500", "503", "529"})
"""Faults answered at once with an HTTP error status."""

DEFAULT_RANDOM_KINDS = ("429", "529", "500", "garbage")
"""Kinds that ``fault_rate`` picks among unless told otherwise (no ``timeout``: it is slow)."""


def count_tokens(text: str) -> int:
    """Deterministic token estimate: ``ceil(len(text) / 4)`` (0 for an empty text)."""
    return math.ceil(len(text) / 4)


def truncate(text: str, max_tokens: int) -> tuple[str, bool]:
    """``text`` cut to ``max_tokens`` tokens (4 characters each), and whether it was cut."""
    limit = 4 * max_tokens
    if len(text) <= limit:
        return text, False
    return text[:limit], True


def _check_kinds(kinds: Iterable[str]) -> list[str]:
    out = list(kinds)
    bad = [k for k in out if k not in FAULT_KINDS]
    if bad:
        raise ValueError(f"unknown fault kind(s) {bad!r}; expected some of {sorted(FAULT_KINDS)}")
    return out


class FaultPlan:
    """Which fault the next call gets: a schedule first, then a seeded coin.

    ``schedule`` is consumed one entry per call; once it is empty each call is faulted with
    probability ``rate``, the kind drawn uniformly from ``kinds`` by ``random.Random(seed)``.
    Not thread-safe by itself: the owning server holds its lock around :meth:`next`.
    """

    def __init__(
        self,
        schedule: Iterable[str] = (),
        rate: float = 0.0,
        kinds: Sequence[str] = DEFAULT_RANDOM_KINDS,
        seed: int = 0,
    ) -> None:
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"fault_rate must be in [0, 1], got {rate!r}")
        self.schedule: deque[str] = deque(_check_kinds(schedule))
        self.rate = rate
        self.kinds = tuple(_check_kinds(kinds))
        if rate > 0 and not self.kinds:
            raise ValueError("fault_rate > 0 needs at least one fault kind")
        self.seed = seed
        self._rng = random.Random(seed)

    def next(self) -> str:
        if self.schedule:
            return self.schedule.popleft()
        if self.rate > 0 and self._rng.random() < self.rate:
            return self._rng.choice(self.kinds)
        return "ok"


class DropConnection(Response):
    """An ASGI response that promises a body it never sends, so the server closes the socket.

    uvicorn closes the transport when an app returns mid-response, which the client sees as the
    peer hanging up (``httpx.RemoteProtocolError`` → the SDKs' ``APIConnectionError``).
    """

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        await send(
            {
                "type": "http.response.start",
                "status": 200,
                "headers": [(b"content-type", b"application/json"), (b"content-length", b"1000")],
            }
        )
        await send({"type": "http.response.body", "body": b'{"id": ', "more_body": True})


class _Server(uvicorn.Server):
    """uvicorn's server, checking for ``should_exit`` every 10 ms instead of every 100 ms.

    Tests start and stop a fake per test, so the stop latency adds up; the tick only refreshes
    the ``date`` header (every 10th tick here, i.e. every 0.1 s) besides checking for exit.
    """

    async def main_loop(self) -> None:
        if not hasattr(self, "on_tick"):  # a uvicorn without the hook: keep its loop
            await super().main_loop()
            return
        counter = 0
        while not await self.on_tick(counter):
            counter = (counter + 1) % 864_000
            await asyncio.sleep(0.01)


class FakeLLMServer:
    """Base of the fakes: lifecycle, answer function, faults, latency and counters.

    Use as a context manager (``with FakeX(...) as fake:``) or call :meth:`start` / :meth:`stop`.
    ``answer``, ``latency``, ``hang``, ``retry_after`` and ``should_retry`` are plain attributes
    that a test may change while the server runs; faults change through :attr:`faults` or
    :meth:`set_faults`.
    """

    #: Name used in thread names and log lines.
    provider = "llm"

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
        self.answer = answer
        self.garbage = garbage
        self.latency = latency
        self.hang = hang
        self.retry_after = retry_after
        self.should_retry = should_retry
        self.api_key = api_key
        self.host = host
        self._lock = threading.Lock()
        self._plan = FaultPlan(faults, fault_rate, fault_kinds, seed)
        self._server: uvicorn.Server | None = None
        self._thread: threading.Thread | None = None
        self._socket: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closing: asyncio.Event | None = None
        self.port: int | None = None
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

    def _usage_keys(self) -> tuple[str, ...]:
        raise NotImplementedError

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
        checked = _check_kinds(schedule)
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

    async def _sleep(self, seconds: float) -> None:
        """Sleep without blocking other requests; cut short when the server stops."""
        if seconds <= 0:
            return
        if self._closing is None:
            await asyncio.sleep(seconds)
            return
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._closing.wait(), seconds)

    # -------------------------------------------------------- completion calls

    def _reject(self, request: Request, body: Any) -> tuple[str, Response] | None:
        """``(outcome, error response)`` for a call that fails auth or validation, else None."""
        raise NotImplementedError

    def _fault_response(self, kind: str) -> Response:
        """The error response of a status fault (``"429"``, ``"500"``, ``"503"``, ``"529"``)."""
        raise NotImplementedError

    def _complete(self, body: dict[str, Any], *, garbage: bool) -> tuple[dict[str, Any], dict]:
        """``(response JSON, usage to add to the totals)`` for a validated request."""
        raise NotImplementedError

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

    # ---------------------------------------------------------------- lifecycle

    def _build_app(self) -> FastAPI:
        raise NotImplementedError

    @contextlib.asynccontextmanager
    async def _lifespan(self, app: FastAPI) -> AsyncIterator[None]:
        self._loop = asyncio.get_running_loop()
        self._closing = asyncio.Event()
        yield

    @property
    def url(self) -> str:
        """``http://127.0.0.1:<port>``, without a trailing slash."""
        if self.port is None:
            raise RuntimeError(f"{type(self).__name__} is not running; call start() first")
        return f"http://{self.host}:{self.port}"

    def start(self, timeout: float = 10.0) -> Self:
        """Serve on a free port and return once the port answers."""
        if self._thread is not None:
            raise RuntimeError(f"{type(self).__name__} is already running on {self.url}")
        # proto=IPPROTO_TCP, not 0: asyncio turns Nagle off (TCP_NODELAY) only on sockets that
        # say they are TCP, and with Nagle on every keep-alive response waited ~40 ms for the
        # client's delayed ACK between its header and body writes.
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((self.host, 0))
        sock.listen(128)
        self._socket = sock
        self.port = int(sock.getsockname()[1])
        config = uvicorn.Config(
            self._build_app(),
            loop="asyncio",
            http="h11",
            ws="none",
            lifespan="on",
            log_config=None,  # leave the test process's logging configuration alone
            access_log=False,
            timeout_graceful_shutdown=2,
        )
        self._server = _Server(config)
        self._thread = threading.Thread(
            target=self._server.run,
            kwargs={"sockets": [sock]},
            name=f"fake-{self.provider}-{self.port}",
            daemon=True,
        )
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"fake {self.provider} server did not start on port {self.port}")
            time.sleep(0.005)
        # `started` is set once uvicorn listens; a connect proves the port answers.
        with socket.create_connection((self.host, self.port), timeout=timeout):
            pass
        log.debug("fake %s server listening on %s", self.provider, self.url)
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the server, wake sleeping requests, join the thread and free the port."""
        server, thread = self._server, self._thread
        if server is not None:
            if self._loop is not None and self._closing is not None and not self._loop.is_closed():
                with contextlib.suppress(RuntimeError):  # loop already stopped
                    self._loop.call_soon_threadsafe(self._closing.set)
            server.should_exit = True
        if thread is not None:
            thread.join(timeout / 2)
            if thread.is_alive() and server is not None:
                server.force_exit = True
                thread.join(timeout / 2)
            if thread.is_alive():
                log.warning("fake %s server thread did not stop", self.provider)
        if self._socket is not None:
            self._socket.close()
        self._server = self._thread = self._socket = None
        self._loop = self._closing = None
        self.port = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
