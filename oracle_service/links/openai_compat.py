"""The ``openai`` link: any OpenAI-compatible chat-completions endpoint, official SDK.

Groq, a local Ollama (``OPENAI_BASE_URL=http://localhost:11434/v1``, model ``phi3``), vLLM,
OpenAI itself: set ``OPENAI_BASE_URL``, ``OPENAI_API_KEY`` (any string for servers that ignore
it) and ``ORACLE_OPENAI_MODEL``. The static prompt part goes first as the system message, so
providers with automatic prefix caching reuse it.

With ``ORACLE_LLM_STRUCTURED`` other than ``off`` each request also asks for a structured answer
(:mod:`oracle_service.links.structured`), read first; the ``Final decision:`` line of a free
answer is the fallback. A server that refuses the mode's field fails every call the way any
HTTP error does (a 5xx is retried, a 4xx is not; then the link passes and the chain's next link
answers, ``fallback: true``); the error it logs names the setting.
"""

from __future__ import annotations

import logging
from typing import Any

from oracle_service.budget import Usage
from oracle_service.domain.parsing import parse_structured_action
from oracle_service.errors import (
    LLMError,
    LLMRateLimited,
    LLMRejected,
    LLMTimeout,
    UnparsableAnswer,
)
from oracle_service.links.base import Answer, Query
from oracle_service.links.llm import Completion, LLMLink, retry_after_seconds
from oracle_service.links.structured import StructuredMode, model_id, request_fields

log = logging.getLogger(__name__)

# Statuses a server answers a request field it does not take with: OpenAI and vLLM 400, a
# FastAPI server 422, llama-cpp-python's server 500 (its validation errors are 500s).
REFUSAL_STATUSES = frozenset({400, 422, 500})


class OpenAICompatLink(LLMLink):
    name = "openai"

    def __init__(self, *, structured: StructuredMode = "off", **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.structured = structured
        self._fields = request_fields(structured)  # raises on an unknown mode
        self._refusal_logged = False

    @property
    def model(self) -> str:
        return model_id(self.model_name, self.structured)

    @property
    def why_unavailable(self) -> str | None:
        if not self.base_url:
            return "OPENAI_BASE_URL is not set (e.g. http://localhost:11434/v1 for Ollama)"
        return None

    def client(self) -> Any:
        if self._client is None:
            import openai

            self._client = openai.AsyncOpenAI(
                api_key=self.api_key or "not-needed",
                base_url=self.base_url,
                max_retries=0,
                timeout=self.options.timeout,
            )
        return self._client

    async def request(self, system: str, messages: list[dict[str, str]]) -> Completion:
        import openai

        try:
            response = await self.client().chat.completions.create(
                model=self.model_name,
                messages=[{"role": "system", "content": system}, *messages],
                temperature=0,
                max_tokens=self.options.max_tokens,
                **self._fields,
            )
        except openai.APITimeoutError as exc:
            raise LLMTimeout(str(exc)) from exc
        except openai.APIStatusError as exc:
            status = exc.status_code
            message = f"HTTP {status}: {exc.message}"
            if self.structured != "off" and status in REFUSAL_STATUSES:
                message += (
                    f" (sent with ORACLE_LLM_STRUCTURED={self.structured}: a server that does not "
                    "take it refuses every call; llama-cpp-python takes json_object, "
                    "llama.cpp grammar, OpenAI and vLLM json_schema)"
                )
                if not self._refusal_logged:
                    self._refusal_logged = True
                    log.warning("the openai link's server refused a request: %s", message)
            if status == 429:
                retry_after = retry_after_seconds(getattr(exc.response, "headers", None))
                raise LLMRateLimited(message, retry_after=retry_after) from exc
            if status >= 500 or status in (408, 409):
                raise LLMError(message) from exc
            raise LLMRejected(message) from exc
        except openai.APIConnectionError as exc:
            raise LLMError(f"connection failed: {exc}") from exc
        choice = response.choices[0] if response.choices else None
        text = (choice.message.content or "") if choice is not None else ""
        u = response.usage
        cached = 0
        if u is not None and getattr(u, "prompt_tokens_details", None) is not None:
            cached = u.prompt_tokens_details.cached_tokens or 0
        usage = Usage(
            input_tokens=((u.prompt_tokens or 0) - cached) if u is not None else 0,
            output_tokens=(u.completion_tokens or 0) if u is not None else 0,
            cache_read_tokens=cached,
        )
        return Completion(
            text=text,
            usage=usage,
            request_id=response.id or "",
            stop_reason=(choice.finish_reason or "") if choice is not None else "",
        )

    def answer_of(self, query: Query, completion: Completion, discount: float = 1.0) -> Answer:
        """A structured answer's action, when the mode is on and the text is one; otherwise
        the free answer's ``Final decision:`` line (``UnparsableAnswer`` when neither)."""
        if self.structured == "off":
            return super().answer_of(query, completion, discount)
        try:
            action = parse_structured_action(completion.text)
        except UnparsableAnswer as exc:
            log.info("openai: no structured answer (%s); reading its Final decision line", exc)
            return super().answer_of(query, completion, discount)
        answer = Answer(action=action, confidence=1.0, rationale=None, model=self.model)
        self._log(query, answer, completion, discount)
        return answer
