"""A fake Anthropic API on loopback that the official ``anthropic`` SDK talks to unmodified.

It speaks the Messages API (``POST /v1/messages``) and the Message Batches API
(``/v1/messages/batches``: create, retrieve, list, cancel, delete, and the JSONL ``results_url``)
with the real request checks, response shapes, error bodies and headers, so a client under test
runs its real retry, timeout and parsing code::

    import anthropic
    from tests.fakes import FakeAnthropic

    def test_backend_retries_rate_limits():
        with FakeAnthropic(answer="Gap is large.\\nFinal decision: FASTER", faults=["429"]) as fake:
            client = anthropic.Anthropic(api_key="test", base_url=fake.url, max_retries=1)
            msg = client.messages.create(model="claude-x", max_tokens=64,
                                         messages=[{"role": "user", "content": "scene"}])
            assert msg.content[0].text.endswith("FASTER")
            assert fake.calls == 2 and fake.ok_calls == 1

Pass ``base_url=fake.url`` (``http://127.0.0.1:<port>``, no ``/v1``: the SDK adds it). The
``fake_anthropic`` fixture in :mod:`tests.fakes.fixtures` yields a running instance.

What the fake simulates, and how:

* Tokens are ``ceil(chars / 4)`` per text segment (a system block, a text block of a message,
  a string message, the JSON of the tool list or of a non-text block); the answer is cut at
  ``4 * max_tokens`` characters (``stop_reason="max_tokens"``) or before the first
  ``stop_sequences`` hit (``"stop_sequence"``).
* Prompt caching: the prefix up to and including the last block marked
  ``cache_control: {"type": "ephemeral"}`` (in tools → system → messages order; a top-level
  ``cache_control`` marks the last block) counts as ``cache_creation_input_tokens`` the first time
  the fake sees it for that model and as ``cache_read_input_tokens`` afterwards; only the rest
  counts as ``input_tokens``. Entries never expire; prefixes under ``min_cache_tokens`` are not
  cached, like the real minimum cacheable length.
* ``answer(system_text, user_text)`` gets the system blocks joined by newlines and the text of
  the *last* user message.
* Streaming (``stream: true``) is refused with a 400: the fake answers whole messages only.
* Authentication: this SDK version sends ``api_key`` as ``Authorization: Bearer <key>``; older
  ones and raw HTTP callers send ``x-api-key``. Either is accepted; neither gives a 401
  ``authentication_error``. The ``anthropic-version`` header is required (400 otherwise).
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any, cast

from fastapi import FastAPI
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import Request
from starlette.responses import JSONResponse, Response, StreamingResponse

from tests.fakes._common import (
    FAULT_KINDS,
    FakeLLMServer,
    count_tokens,
    truncate,
)

USAGE_KEYS = (
    "input_tokens",
    "output_tokens",
    "cache_creation_input_tokens",
    "cache_read_input_tokens",
)

# Top-level fields the Messages API takes (this SDK's `messages.create` plus the sampling
# fields older SDKs sent and `extra_body` still can); anything else is "Extra inputs".
MESSAGE_FIELDS = frozenset(
    {
        "model",
        "max_tokens",
        "messages",
        "system",
        "cache_control",
        "container",
        "context_management",
        "diagnostics",
        "inference_geo",
        "mcp_servers",
        "metadata",
        "output_config",
        "service_tier",
        "speed",
        "stop_sequences",
        "stream",
        "temperature",
        "thinking",
        "tool_choice",
        "tools",
        "top_k",
        "top_p",
    }
)

ERROR_TYPES = {
    400: "invalid_request_error",
    401: "authentication_error",
    403: "permission_error",
    404: "not_found_error",
    405: "invalid_request_error",
    413: "request_too_large",
    429: "rate_limit_error",
    500: "api_error",
    503: "api_error",
    529: "overloaded_error",
}

FAULT_MESSAGES = {
    "429": "Number of requests has exceeded your rate limit (fake).",
    "500": "Internal server error (fake).",
    "503": "Service unavailable (fake).",
    "529": "Overloaded (fake).",
}

# How a fault in a batch item shows up: the item's `errored` result carries this error type.
BATCH_FAULT_ERRORS = {
    "429": "rate_limit_error",
    "500": "api_error",
    "503": "api_error",
    "529": "overloaded_error",
    "timeout": "api_error",
    "disconnect": "api_error",
}

CUSTOM_ID = re.compile(r"^[a-zA-Z0-9_-]{1,64}$")
BATCH_PATH = "/v1/messages/batches"


class InvalidRequest(ValueError):
    """A request the real API would refuse with 400 ``invalid_request_error``."""


def _rfc3339(ts: float) -> str:
    return datetime.fromtimestamp(ts, UTC).isoformat().replace("+00:00", "Z")


@dataclass
class Segment:
    """One countable piece of a prompt and whether a cache breakpoint sits on it."""

    text: str
    marked: bool = False
    ttl: str = "5m"


@dataclass
class Prompt:
    """What the fake needs from a validated Messages request."""

    model: str
    max_tokens: int
    system_text: str
    user_text: str
    segments: list[Segment]
    stop_sequences: list[str]


def _check_cache_control(value: Any, where: str) -> str:
    if not isinstance(value, dict) or value.get("type") != "ephemeral":
        raise InvalidRequest(f"{where}.cache_control: expected {{'type': 'ephemeral'}}")
    ttl = value.get("ttl", "5m")
    if ttl not in ("5m", "1h"):
        raise InvalidRequest(f"{where}.cache_control.ttl: expected '5m' or '1h', got {ttl!r}")
    return str(ttl)


def _block_segment(block: Any, where: str) -> Segment:
    if not isinstance(block, dict) or not isinstance(block.get("type"), str):
        raise InvalidRequest(f"{where}: expected a content block object with a 'type'")
    ttl = "5m"
    if "cache_control" in block and block["cache_control"] is not None:
        ttl = _check_cache_control(block["cache_control"], where)
    marked = block.get("cache_control") is not None
    if block["type"] == "text":
        text = block.get("text")
        if not isinstance(text, str):
            raise InvalidRequest(f"{where}.text: Field required")
        if not text:
            raise InvalidRequest(f"{where}: text content blocks must be non-empty")
        return Segment(text, marked, ttl)
    rest = {k: v for k, v in block.items() if k != "cache_control"}
    return Segment(json.dumps(rest, sort_keys=True), marked, ttl)


def parse_prompt(body: Any) -> Prompt:
    """Validate a Messages API body like the real API does; raise :class:`InvalidRequest`."""
    if not isinstance(body, dict):
        raise InvalidRequest("Request body must be a JSON object")
    extra = sorted(set(body) - MESSAGE_FIELDS)
    if extra:
        raise InvalidRequest(f"{extra[0]}: Extra inputs are not permitted")
    for name in ("model", "max_tokens", "messages"):
        if name not in body:
            raise InvalidRequest(f"{name}: Field required")
    model = body["model"]
    if not isinstance(model, str) or not model:
        raise InvalidRequest(f"model: expected a non-empty string, got {model!r}")
    max_tokens = body["max_tokens"]
    if isinstance(max_tokens, bool) or not isinstance(max_tokens, int) or max_tokens < 1:
        raise InvalidRequest(f"max_tokens: expected an integer >= 1, got {max_tokens!r}")
    if body.get("stream"):
        raise InvalidRequest("stream: the fake Anthropic server does not stream; omit `stream`")
    for name, low, high in (("temperature", 0.0, 1.0), ("top_p", 0.0, 1.0)):
        value = body.get(name)
        if value is not None and (not isinstance(value, int | float) or not low <= value <= high):
            raise InvalidRequest(f"{name}: expected a number in [{low}, {high}], got {value!r}")
    stops = body.get("stop_sequences") or []
    if not isinstance(stops, list) or not all(isinstance(s, str) and s for s in stops):
        raise InvalidRequest("stop_sequences: expected a list of non-empty strings")

    segments: list[Segment] = []
    tools = body.get("tools")
    if tools:
        if not isinstance(tools, list):
            raise InvalidRequest("tools: expected a list")
        controls = [t.get("cache_control") for t in tools if isinstance(t, dict)]
        ttls = [_check_cache_control(c, "tools") for c in controls if c is not None]
        tools_text = json.dumps(tools, sort_keys=True)
        segments.append(Segment(tools_text, bool(ttls), ttls[-1] if ttls else "5m"))

    system = body.get("system")
    system_parts: list[str] = []
    if isinstance(system, str):
        if system:
            segments.append(Segment(system))
            system_parts.append(system)
    elif isinstance(system, list):
        for i, block in enumerate(system):
            if not isinstance(block, dict) or block.get("type") != "text":
                raise InvalidRequest(f"system.{i}: expected a text block {{'type': 'text', ...}}")
            seg = _block_segment(block, f"system.{i}")
            segments.append(seg)
            system_parts.append(seg.text)
    elif system is not None:
        raise InvalidRequest(f"system: expected a string or a list of text blocks, got {system!r}")

    messages = body["messages"]
    if not isinstance(messages, list) or not messages:
        raise InvalidRequest("messages: at least one message is required")
    user_text = ""
    for i, message in enumerate(messages):
        where = f"messages.{i}"
        if not isinstance(message, dict):
            raise InvalidRequest(f"{where}: expected an object with 'role' and 'content'")
        role = message.get("role")
        if role not in ("user", "assistant"):
            raise InvalidRequest(f"{where}.role: expected 'user' or 'assistant', got {role!r}")
        if "content" not in message:
            raise InvalidRequest(f"{where}.content: Field required")
        content = message["content"]
        if isinstance(content, str):
            if not content and i < len(messages) - 1:
                raise InvalidRequest(f"{where}: messages must have non-empty content")
            parts = [Segment(content)]
        elif isinstance(content, list):
            parts = [_block_segment(b, f"{where}.content.{j}") for j, b in enumerate(content)]
        else:
            raise InvalidRequest(f"{where}.content: expected a string or a list of blocks")
        segments.extend(parts)
        if role == "user":
            texts = (
                [content]
                if isinstance(content, str)
                else [b["text"] for b in content if b.get("type") == "text"]
            )
            user_text = "\n".join(texts)
    top_cache = body.get("cache_control")
    if top_cache is not None:
        segments[-1].ttl = _check_cache_control(top_cache, "top level")
        segments[-1].marked = True
    return Prompt(model, max_tokens, "\n".join(system_parts), user_text, segments, stops)


@dataclass
class Batch:
    """A Message Batch and what the fake knows about its progress."""

    id: str
    created_at: float  # [s] wall clock
    requests: list[tuple[str, dict[str, Any]]]
    polls: int = 0  # retrieves seen so far
    status: str = "in_progress"
    ended_at: float | None = None
    results: list[dict[str, Any]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)


class FakeAnthropic(FakeLLMServer):
    """A fake Anthropic API. See the module docstring for the simulated behaviour.

    Arguments beyond :class:`~tests.fakes._common.FakeLLMServer`'s (``answer``, ``latency``,
    ``faults``, ``fault_rate``, ``fault_kinds``, ``seed``, ``hang``, ``retry_after``,
    ``should_retry``, ``api_key``, ``garbage``):

    * ``batch_delay``: [s] a batch stays ``in_progress`` at least this long after creation.
    * ``batch_pending_polls``: retrieves that still report ``in_progress`` (0: the first
      retrieve, including the one inside ``batches.results()``, sees it ended).
    * ``batch_faults``: schedule of fault names consumed one per batch item, in request order;
      ``"ok"``/``"garbage"`` succeed, the others give the item an ``errored`` result.
    * ``min_cache_tokens``: prefixes shorter than this are not cached.

    Counters besides the base ones: ``batch_requests`` (items received in batches),
    ``batches_created``, ``batch_usage`` (token totals of succeeded batch items, also included in
    ``usage``). Batch messages carry ``usage.service_tier == "batch"`` so a caller can price them
    at the batch discount.
    """

    provider = "anthropic"

    def __init__(
        self,
        *args: Any,
        batch_delay: float = 0.0,
        batch_pending_polls: int = 0,
        batch_faults: Iterable[str] = (),
        min_cache_tokens: int = 0,
        **kwargs: Any,
    ) -> None:
        self._batch_lock = threading.Lock()
        self._cache: set[tuple[str, tuple[str, ...]]] = set()
        self._batches: dict[str, Batch] = {}
        self._message_seq = 0
        super().__init__(*args, **kwargs)
        self.batch_delay = batch_delay
        self.batch_pending_polls = batch_pending_polls
        self.batch_faults = batch_faults
        self.min_cache_tokens = min_cache_tokens

    # ----------------------------------------------------------------- counters

    def _usage_keys(self) -> tuple[str, ...]:
        return USAGE_KEYS

    def _reset_counters(self) -> None:
        super()._reset_counters()
        self._batch_requests = 0
        self._batches_created = 0
        self._batch_usage = dict.fromkeys(USAGE_KEYS, 0)

    @property
    def batch_requests(self) -> int:
        """Individual requests received inside Message Batches."""
        with self._lock:
            return self._batch_requests

    @property
    def batches_created(self) -> int:
        with self._lock:
            return self._batches_created

    @property
    def batch_usage(self) -> dict[str, int]:
        """Token totals of succeeded batch items (already part of :attr:`usage`)."""
        with self._lock:
            return dict(self._batch_usage)

    @property
    def batch_faults(self) -> list[str]:
        with self._lock:
            return list(self._batch_faults)

    @batch_faults.setter
    def batch_faults(self, schedule: Iterable[str]) -> None:
        kinds = list(schedule)
        bad = [k for k in kinds if k not in FAULT_KINDS]
        if bad:
            raise ValueError(f"unknown batch fault kind(s) {bad!r}; expected {sorted(FAULT_KINDS)}")
        with self._lock:
            self._batch_faults: deque[str] = deque(kinds)

    def clear_cache(self) -> None:
        """Forget every cached prefix: the next cached request writes the cache again."""
        with self._lock:
            self._cache.clear()

    # ---------------------------------------------------------------- responses

    def error_response(
        self, status: int, message: str, headers: dict[str, str] | None = None
    ) -> JSONResponse:
        """An error in the real API's shape: ``{"type": "error", "error": {...}}``."""
        request_id = self._next_id("req_fake")
        body = {
            "type": "error",
            "error": {"type": ERROR_TYPES.get(status, "api_error"), "message": message},
            "request_id": request_id,
        }
        return JSONResponse(
            body, status_code=status, headers={"request-id": request_id, **(headers or {})}
        )

    def _next_id(self, prefix: str) -> str:
        with self._lock:
            self._message_seq += 1
            return f"{prefix}_{self._message_seq:024d}"

    def _check_headers(self, request: Request) -> tuple[str, Response] | None:
        key = request.headers.get("x-api-key")
        auth = request.headers.get("authorization", "")
        if key is None and auth.lower().startswith("bearer "):
            key = auth[7:].strip()
        if not key:
            return "401", self.error_response(401, "x-api-key header is required")
        if self.api_key is not None and key != self.api_key:
            return "401", self.error_response(401, "invalid x-api-key")
        if not request.headers.get("anthropic-version"):
            return "400", self.error_response(400, "anthropic-version: header is required")
        return None

    def _reject(self, request: Request, body: Any) -> tuple[str, Response] | None:
        rejected = self._check_headers(request)
        if rejected is not None:
            return rejected
        try:
            parse_prompt(body)
        except InvalidRequest as exc:
            return "400", self.error_response(400, str(exc))
        return None

    def _fault_response(self, kind: str) -> Response:
        status = int(kind)
        return self.error_response(status, FAULT_MESSAGES[kind], self._error_headers(status))

    def _success_headers(self, number: int) -> dict[str, str]:
        return {"request-id": f"req_fake_{number:024d}"}

    def _cache_split(self, prompt: Prompt) -> dict[str, Any]:
        """Input token counts, with the cached prefix written or read."""
        tokens = [count_tokens(s.text) for s in prompt.segments]
        marks = [i for i, s in enumerate(prompt.segments) if s.marked]
        usage: dict[str, Any] = {
            "input_tokens": sum(tokens),
            "cache_creation_input_tokens": 0,
            "cache_read_input_tokens": 0,
            "cache_creation": {"ephemeral_5m_input_tokens": 0, "ephemeral_1h_input_tokens": 0},
        }
        if not marks:
            return usage
        last = marks[-1]
        prefix_tokens = sum(tokens[: last + 1])
        if prefix_tokens < self.min_cache_tokens:
            return usage
        key = (prompt.model, tuple(s.text for s in prompt.segments[: last + 1]))
        with self._lock:
            hit = key in self._cache
            self._cache.add(key)
        usage["input_tokens"] = sum(tokens[last + 1 :])
        if hit:
            usage["cache_read_input_tokens"] = prefix_tokens
        else:
            usage["cache_creation_input_tokens"] = prefix_tokens
            ttl = prompt.segments[last].ttl
            usage["cache_creation"][f"ephemeral_{ttl}_input_tokens"] = prefix_tokens
        return usage

    def message(
        self, body: dict[str, Any], *, garbage: bool = False, tier: str = "standard"
    ) -> dict[str, Any]:
        """The Message JSON the fake answers ``body`` with (updates the prompt cache)."""
        prompt = parse_prompt(body)
        text = self._answer_text(prompt.system_text, prompt.user_text, garbage=garbage)
        stop_reason, stop_sequence = "end_turn", None
        hits = [(text.find(s), s) for s in prompt.stop_sequences if s in text]
        if hits:
            at, stop_sequence = min(hits)
            text, stop_reason = text[:at], "stop_sequence"
        text, cut = truncate(text, prompt.max_tokens)
        if cut:
            stop_reason, stop_sequence = "max_tokens", None
        usage = self._cache_split(prompt)
        usage["output_tokens"] = count_tokens(text)
        usage["service_tier"] = tier
        return {
            "id": self._next_id("msg_fake"),
            "type": "message",
            "role": "assistant",
            "model": prompt.model,
            "content": [{"type": "text", "text": text}],
            "stop_reason": stop_reason,
            "stop_sequence": stop_sequence,
            "stop_details": None,
            "container": None,
            "usage": usage,
        }

    def _complete(self, body: dict[str, Any], *, garbage: bool) -> tuple[dict[str, Any], dict]:
        payload = self.message(body, garbage=garbage)
        return payload, payload["usage"]

    # ------------------------------------------------------------------ batches

    def _batch_json(self, batch: Batch) -> dict[str, Any]:
        ended = batch.status == "ended"
        counts = dict.fromkeys(("processing", "succeeded", "errored", "canceled", "expired"), 0)
        if ended:
            counts.update(batch.counts)
        else:
            counts["processing"] = len(batch.requests)
        return {
            "id": batch.id,
            "type": "message_batch",
            "processing_status": batch.status,
            "request_counts": counts,
            "created_at": _rfc3339(batch.created_at),
            "expires_at": _rfc3339(batch.created_at + timedelta(hours=24).total_seconds()),
            "ended_at": _rfc3339(batch.ended_at) if batch.ended_at is not None else None,
            "archived_at": None,
            "cancel_initiated_at": None,
            "results_url": f"{self.url}{BATCH_PATH}/{batch.id}/results" if ended else None,
        }

    def _next_batch_fault(self) -> str:
        with self._lock:
            return self._batch_faults.popleft() if self._batch_faults else "ok"

    def _finish(self, batch: Batch) -> None:
        """Answer every item of ``batch`` and mark it ended (call with the batch lock held)."""
        counts = {"succeeded": 0, "errored": 0, "canceled": 0, "expired": 0}
        for custom_id, params in batch.requests:
            kind = self._next_batch_fault()
            if kind in BATCH_FAULT_ERRORS:
                error_type = BATCH_FAULT_ERRORS[kind]
                result: dict[str, Any] = {
                    "type": "errored",
                    "error": {
                        "type": "error",
                        "error": {"type": error_type, "message": f"injected {kind} fault (fake)"},
                        "request_id": self._next_id("req_fake"),
                    },
                }
                counts["errored"] += 1
            else:
                message = self.message(params, garbage=kind == "garbage", tier="batch")
                result = {"type": "succeeded", "message": message}
                counts["succeeded"] += 1
                self._add_usage(message["usage"])
                with self._lock:
                    for key in USAGE_KEYS:
                        self._batch_usage[key] += int(message["usage"][key])
            batch.results.append({"custom_id": custom_id, "result": result})
        batch.status, batch.ended_at, batch.counts = "ended", time.time(), counts

    def _maybe_finish(self, batch: Batch, *, poll: bool) -> None:
        with self._batch_lock:
            if batch.status != "in_progress":
                return
            if poll:
                batch.polls += 1
            waited = time.time() - batch.created_at >= self.batch_delay
            if waited and batch.polls > self.batch_pending_polls:
                self._finish(batch)

    def _find_batch(self, batch_id: str) -> Batch | Response:
        batch = self._batches.get(batch_id)
        if batch is None:
            return self.error_response(404, f"No message batch with id {batch_id!r} (fake)")
        return batch

    async def _create_batch(self, request: Request) -> Response:
        rejected = self._check_headers(request)
        if rejected is not None:
            return rejected[1]
        try:
            body = json.loads(await request.body())
        except ValueError:
            return self.error_response(400, "Request body is not valid JSON")
        requests = body.get("requests") if isinstance(body, dict) else None
        if not isinstance(requests, list) or not requests:
            return self.error_response(400, "requests: at least one request is required")
        seen: set[str] = set()
        items: list[tuple[str, dict[str, Any]]] = []
        for i, item in enumerate(requests):
            custom_id = item.get("custom_id") if isinstance(item, dict) else None
            params = item.get("params") if isinstance(item, dict) else None
            if not isinstance(custom_id, str) or not CUSTOM_ID.match(custom_id):
                msg = f"requests.{i}.custom_id: expected 1-64 of [a-zA-Z0-9_-], got {custom_id!r}"
                return self.error_response(400, msg)
            if custom_id in seen:
                return self.error_response(400, f"requests.{i}.custom_id: duplicate {custom_id!r}")
            seen.add(custom_id)
            try:
                parse_prompt(params)
            except InvalidRequest as exc:
                return self.error_response(400, f"requests.{i}.params.{exc}")
            items.append((custom_id, cast(dict[str, Any], params)))  # parse_prompt checked it
        batch = Batch(id=self._next_id("msgbatch_fake"), created_at=time.time(), requests=items)
        with self._batch_lock:
            self._batches[batch.id] = batch
        with self._lock:
            self._batch_requests += len(items)
            self._batches_created += 1
        return JSONResponse(self._batch_json(batch))

    async def _retrieve_batch(self, request: Request, batch_id: str) -> Response:
        rejected = self._check_headers(request)
        if rejected is not None:
            return rejected[1]
        batch = self._find_batch(batch_id)
        if isinstance(batch, Response):
            return batch
        self._maybe_finish(batch, poll=True)
        return JSONResponse(self._batch_json(batch))

    async def _list_batches(self, request: Request) -> Response:
        rejected = self._check_headers(request)
        if rejected is not None:
            return rejected[1]
        with self._batch_lock:
            batches = sorted(self._batches.values(), key=lambda b: b.created_at, reverse=True)
        data = [self._batch_json(b) for b in batches]
        return JSONResponse(
            {
                "data": data,
                "has_more": False,
                "first_id": data[0]["id"] if data else None,
                "last_id": data[-1]["id"] if data else None,
            }
        )

    async def _cancel_batch(self, request: Request, batch_id: str) -> Response:
        rejected = self._check_headers(request)
        if rejected is not None:
            return rejected[1]
        batch = self._find_batch(batch_id)
        if isinstance(batch, Response):
            return batch
        with self._batch_lock:
            if batch.status == "in_progress":
                batch.results = [
                    {"custom_id": cid, "result": {"type": "canceled"}} for cid, _ in batch.requests
                ]
                batch.counts = {"canceled": len(batch.requests)}
                batch.status, batch.ended_at = "ended", time.time()
        return JSONResponse(self._batch_json(batch))

    async def _delete_batch(self, request: Request, batch_id: str) -> Response:
        rejected = self._check_headers(request)
        if rejected is not None:
            return rejected[1]
        batch = self._find_batch(batch_id)
        if isinstance(batch, Response):
            return batch
        if batch.status != "ended":
            return self.error_response(400, f"Batch {batch_id} is still in progress; cancel it")
        with self._batch_lock:
            del self._batches[batch_id]
        return JSONResponse({"id": batch_id, "type": "message_batch_deleted"})

    async def _batch_results(self, request: Request, batch_id: str) -> Response:
        rejected = self._check_headers(request)
        if rejected is not None:
            return rejected[1]
        batch = self._find_batch(batch_id)
        if isinstance(batch, Response):
            return batch
        self._maybe_finish(batch, poll=False)
        if batch.status != "ended":
            return self.error_response(400, f"Batch {batch_id} has not finished processing")
        lines = [json.dumps(r) + "\n" for r in batch.results]

        def stream() -> Iterator[bytes]:
            for line in lines:  # one chunk per line, as a JSONL download streams
                yield line.encode()

        return StreamingResponse(stream(), media_type="application/binary")

    # ---------------------------------------------------------------------- app

    def _build_app(self) -> FastAPI:
        app = FastAPI(title="fake anthropic", lifespan=self._lifespan, openapi_url=None)
        app.add_api_route("/v1/messages", self._handle_completion, methods=["POST"])
        app.add_api_route(BATCH_PATH, self._create_batch, methods=["POST"])
        app.add_api_route(BATCH_PATH, self._list_batches, methods=["GET"])
        app.add_api_route(BATCH_PATH + "/{batch_id}", self._retrieve_batch, methods=["GET"])
        app.add_api_route(BATCH_PATH + "/{batch_id}", self._delete_batch, methods=["DELETE"])
        app.add_api_route(BATCH_PATH + "/{batch_id}/cancel", self._cancel_batch, methods=["POST"])
        app.add_api_route(BATCH_PATH + "/{batch_id}/results", self._batch_results, methods=["GET"])

        async def http_error(request: Request, exc: Exception) -> Response:
            status = getattr(exc, "status_code", 500)
            return self.error_response(status, f"{request.method} {request.url.path}: {exc}")

        app.add_exception_handler(StarletteHTTPException, http_error)
        return app


__all__ = ["FakeAnthropic", "InvalidRequest", "parse_prompt"]
