"""The Messages API (``POST /v1/messages``): auth headers, error bodies, prompt caching, messages.

:class:`AnthropicMessages` answers one message the way the real API does: the request checked by
:func:`~fakes.anthropic.request.parse_prompt`, the answer cut at ``max_tokens`` or a stop
sequence, and the input tokens split into cache writes, cache reads and the uncached rest.
"""

from __future__ import annotations

from typing import Any

from starlette.requests import Request
from starlette.responses import JSONResponse, Response

from fakes.answers import count_tokens, truncate
from fakes.anthropic.request import InvalidRequest, Prompt, parse_prompt
from fakes.server import FakeLLMServer

USAGE_KEYS = (
    "input_tokens",
    "output_tokens",
    "cache_creation_input_tokens",
    "cache_read_input_tokens",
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


class AnthropicMessages(FakeLLMServer):
    """The Messages API half of :class:`~fakes.anthropic.FakeAnthropic`.

    ``min_cache_tokens``: prefixes shorter than this are not cached. The prompt cache (model,
    prefix texts) lives as long as the server; :meth:`clear_cache` empties it.
    """

    provider = "anthropic"

    def __init__(self, *args: Any, min_cache_tokens: int = 0, **kwargs: Any) -> None:
        self._cache: set[tuple[str, tuple[str, ...]]] = set()
        self._message_seq = 0
        super().__init__(*args, **kwargs)
        self.min_cache_tokens = min_cache_tokens

    def _usage_keys(self) -> tuple[str, ...]:
        return USAGE_KEYS

    def clear_cache(self) -> None:
        """Forget every cached prefix: the next cached request writes the cache again."""
        with self._lock:
            self._cache.clear()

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
