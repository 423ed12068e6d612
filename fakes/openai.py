"""A fake OpenAI-compatible chat completions server (as Groq, Ollama and vLLM expose) on loopback.

The official ``openai`` SDK talks to it unmodified::

    import openai
    from fakes import FakeOpenAI

    def test_backend_gives_up_on_bad_key():
        with FakeOpenAI(api_key="right") as fake:
            client = openai.OpenAI(api_key="wrong", base_url=fake.base_url, max_retries=0)
            with pytest.raises(openai.AuthenticationError):
                client.chat.completions.create(
                    model="llama-3.1-8b", messages=[{"role": "user", "content": "scene"}]
                )

Pass ``base_url=fake.base_url`` (``http://127.0.0.1:<port>/v1``), the way Groq
(``https://api.groq.com/openai/v1``), Ollama (``http://localhost:11434/v1``) and vLLM are
configured; the SDK then posts to ``{base_url}/chat/completions``. For a client that adds ``/v1``
itself, ``{fake.url}/chat/completions`` is served too. ``GET {base_url}/models`` lists
``models`` (a readiness probe some clients use). The ``fake_openai`` fixture in
:mod:`tests.fakes.fixtures` yields a running instance.

Simulated: ``prompt_tokens`` is the sum of ``ceil(chars / 4)`` over the message texts,
``completion_tokens`` that of the answer; an answer longer than ``max_completion_tokens`` (or
``max_tokens``) tokens is cut with ``finish_reason="length"``. ``answer(system_text, user_text)``
gets the system/developer messages joined by newlines and the last user message. Streaming and
``n > 1`` are refused with a 400. ``Authorization: Bearer <key>`` is required unless
``require_key=False`` (Ollama ignores keys); ``api_key`` pins the one key that is accepted.

Structured answers (:mod:`fakes.constrained`): a request's ``response_format`` (``json_schema``
or ``json_object`` with a ``schema``) or top-level ``grammar`` whose answer is an object with an
``action`` enum is answered ``{"action": "<value>"}``, the value the answer function's text names
last. ``server="llama-cpp-python"`` refuses ``json_schema`` with a 500, as that server does;
``constrain=False`` takes the fields and answers freely, as a server without constrained
decoding does. A ``"garbage"`` fault answers the garbage text whatever the constraint.

Faults: ``"429"`` → 429 ``rate_limit_exceeded``; ``"500"`` → 500 ``server_error``; ``"503"`` and
``"529"`` → 503 "overloaded" (OpenAI-compatible servers have no 529; the alias lets a fault
schedule be shared with :class:`~fakes.anthropic.FakeAnthropic`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import Request
from starlette.responses import JSONResponse, Response

from fakes.answers import count_tokens, truncate
from fakes.constrained import SERVERS, Refused, constrained_text, constraint_of
from fakes.server import FakeLLMServer

USAGE_KEYS = ("prompt_tokens", "completion_tokens", "total_tokens")
ROLES = frozenset({"system", "developer", "user", "assistant", "tool", "function"})

# fault kind → (HTTP status, error.type, error.code, error.message)
FAULTS = {
    "429": (
        429,
        "requests",
        "rate_limit_exceeded",
        "Rate limit reached for requests (fake). Please try again later.",
    ),
    "500": (500, "server_error", None, "The server had an error processing your request (fake)."),
    "503": (503, "server_error", "overloaded", "The server is overloaded (fake). Retry later."),
    "529": (503, "server_error", "overloaded", "The server is overloaded (fake). Retry later."),
}


class InvalidRequest(ValueError):
    """A request an OpenAI-compatible server would refuse with 400."""


def _content_text(content: Any, where: str) -> str:
    if content is None or isinstance(content, str):
        return content or ""
    if isinstance(content, list):
        texts = []
        for j, part in enumerate(content):
            if not isinstance(part, dict) or not isinstance(part.get("type"), str):
                raise InvalidRequest(f"{where}.content[{j}]: expected a content part with 'type'")
            if part["type"] == "text":
                if not isinstance(part.get("text"), str):
                    raise InvalidRequest(f"{where}.content[{j}].text: required")
                texts.append(part["text"])
        return "\n".join(texts)
    raise InvalidRequest(f"{where}.content: expected a string or a list of parts")


def parse_chat(body: Any) -> tuple[str, str, int, int | None]:
    """``(system_text, user_text, prompt_tokens, max_tokens)`` of a valid chat request."""
    if not isinstance(body, dict):
        raise InvalidRequest("Request body must be a JSON object")
    model = body.get("model")
    if not isinstance(model, str) or not model:
        raise InvalidRequest(f"model: expected a non-empty string, got {model!r}")
    messages = body.get("messages")
    if not isinstance(messages, list) or not messages:
        raise InvalidRequest("messages: expected a non-empty array")
    if body.get("stream"):
        raise InvalidRequest("stream: the fake OpenAI server does not stream; omit `stream`")
    if body.get("n") not in (None, 1):
        raise InvalidRequest(f"n: the fake answers one choice only, got n={body['n']!r}")
    temperature = body.get("temperature")
    if temperature is not None and (
        not isinstance(temperature, int | float) or not 0 <= temperature <= 2
    ):
        raise InvalidRequest(f"temperature: expected a number in [0, 2], got {temperature!r}")
    max_tokens = body.get("max_completion_tokens", body.get("max_tokens"))
    if max_tokens is not None and (
        isinstance(max_tokens, bool) or not isinstance(max_tokens, int) or max_tokens < 1
    ):
        raise InvalidRequest(f"max_completion_tokens: expected an integer >= 1, got {max_tokens!r}")
    system_parts: list[str] = []
    user_text = ""
    prompt_tokens = 0
    for i, message in enumerate(messages):
        where = f"messages[{i}]"
        if not isinstance(message, dict):
            raise InvalidRequest(f"{where}: expected an object with 'role'")
        role = message.get("role")
        if role not in ROLES:
            raise InvalidRequest(f"{where}.role: expected one of {sorted(ROLES)}, got {role!r}")
        if "content" not in message and role != "assistant":
            raise InvalidRequest(f"{where}.content: required")
        text = _content_text(message.get("content"), where)
        prompt_tokens += count_tokens(text)
        if role in ("system", "developer"):
            system_parts.append(text)
        elif role == "user":
            user_text = text
    return "\n".join(system_parts), user_text, prompt_tokens, max_tokens


class FakeOpenAI(FakeLLMServer):
    """A fake OpenAI-compatible chat completions server. See the module docstring.

    Arguments beyond :class:`~fakes.server.FakeLLMServer`'s: ``require_key`` (default
    True: a missing ``Authorization: Bearer`` is a 401) and ``models`` (ids listed by
    ``GET /v1/models``; any model name is answered), ``server`` (``"generic"`` or
    ``"llama-cpp-python"``: which structured-answer forms it takes) and ``constrain`` (default
    True: honour them). ``usage`` totals ``prompt_tokens``, ``completion_tokens`` and
    ``total_tokens``.
    """

    provider = "openai"

    def __init__(
        self,
        *args: Any,
        require_key: bool = True,
        models: Sequence[str] = ("fake-model",),
        server: str = "generic",
        constrain: bool = True,
        **kwargs: Any,
    ) -> None:
        if server not in SERVERS:
            raise ValueError(f"server must be one of {SERVERS}, got {server!r}")
        super().__init__(*args, **kwargs)
        self.require_key = require_key
        self.models = tuple(models)
        self.server = server
        self.constrain = constrain
        self._seq = 0

    @property
    def base_url(self) -> str:
        """What to pass as the SDK's ``base_url``: ``http://127.0.0.1:<port>/v1``."""
        return self.url + "/v1"

    def _usage_keys(self) -> tuple[str, ...]:
        return USAGE_KEYS

    def error_response(
        self,
        status: int,
        message: str,
        *,
        type_: str = "invalid_request_error",
        code: str | None = None,
        param: str | None = None,
        headers: dict[str, str] | None = None,
    ) -> JSONResponse:
        """An error in the OpenAI shape: ``{"error": {"message", "type", "param", "code"}}``."""
        body = {"error": {"message": message, "type": type_, "param": param, "code": code}}
        return JSONResponse(body, status_code=status, headers=headers)

    def _check_auth(self, request: Request) -> Response | None:
        auth = request.headers.get("authorization", "")
        key = auth[7:].strip() if auth.lower().startswith("bearer ") else ""
        if not key:
            if not self.require_key:
                return None
            msg = "You didn't provide an API key. Pass it as 'Authorization: Bearer <key>'."
            return self.error_response(401, msg, code="invalid_api_key")
        if self.api_key is not None and key != self.api_key:
            return self.error_response(401, "Incorrect API key provided.", code="invalid_api_key")
        return None

    def _reject(self, request: Request, body: Any) -> tuple[str, Response] | None:
        denied = self._check_auth(request)
        if denied is not None:
            return "401", denied
        try:
            parse_chat(body)
            constraint_of(body, self.server)
        except InvalidRequest as exc:
            return "400", self.error_response(400, str(exc))
        except Refused as exc:
            type_ = "internal_server_error" if exc.status >= 500 else "invalid_request_error"
            return str(exc.status), self.error_response(exc.status, str(exc), type_=type_)
        return None

    def _fault_response(self, kind: str) -> Response:
        status, type_, code, message = FAULTS[kind]
        headers = self._error_headers(status)
        return self.error_response(status, message, type_=type_, code=code, headers=headers)

    def _success_headers(self, number: int) -> dict[str, str]:
        return {"x-request-id": f"req_fake_{number:024d}"}

    def _complete(self, body: dict[str, Any], *, garbage: bool) -> tuple[dict[str, Any], dict]:
        system_text, user_text, prompt_tokens, max_tokens = parse_chat(body)
        text = self._answer_text(system_text, user_text, garbage=garbage)
        constraint = constraint_of(body, self.server)
        if constraint is not None and self.constrain and not garbage:
            text = constrained_text(constraint, text)
        finish_reason = "stop"
        if max_tokens is not None:
            text, cut = truncate(text, max_tokens)
            finish_reason = "length" if cut else "stop"
        completion_tokens = count_tokens(text)
        usage = {
            "prompt_tokens": prompt_tokens,
            "completion_tokens": completion_tokens,
            "total_tokens": prompt_tokens + completion_tokens,
        }
        with self._lock:
            self._seq += 1
            seq = self._seq
        payload = {
            "id": f"chatcmpl-fake{seq:020d}",
            "object": "chat.completion",
            "created": int(time.time()),
            "model": body["model"],
            "choices": [
                {
                    "index": 0,
                    "message": {"role": "assistant", "content": text, "refusal": None},
                    "logprobs": None,
                    "finish_reason": finish_reason,
                }
            ],
            "usage": usage,
            "system_fingerprint": None,
        }
        return payload, usage

    async def _list_models(self, request: Request) -> Response:
        denied = self._check_auth(request)
        if denied is not None:
            return denied
        data = [{"id": m, "object": "model", "created": 0, "owned_by": "fake"} for m in self.models]
        return JSONResponse({"object": "list", "data": data})

    def _build_app(self) -> FastAPI:
        app = FastAPI(title="fake openai", lifespan=self._lifespan, openapi_url=None)
        for prefix in ("/v1", ""):
            chat = prefix + "/chat/completions"
            app.add_api_route(chat, self._handle_completion, methods=["POST"])
            app.add_api_route(prefix + "/models", self._list_models, methods=["GET"])

        async def http_error(request: Request, exc: Exception) -> Response:
            status = getattr(exc, "status_code", 500)
            msg = f"{request.method} {request.url.path}: {exc}"
            return self.error_response(status, msg, code="not_found" if status == 404 else None)

        app.add_exception_handler(StarletteHTTPException, http_error)
        return app


__all__ = ["FakeOpenAI", "InvalidRequest", "parse_chat"]
