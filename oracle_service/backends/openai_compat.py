"""The ``openai`` link: any OpenAI-compatible chat-completions endpoint, official SDK.

Groq, a local Ollama (``OPENAI_BASE_URL=http://localhost:11434/v1``, model ``phi3``), vLLM,
OpenAI itself: set ``OPENAI_BASE_URL``, ``OPENAI_API_KEY`` (any string for servers that ignore
it) and ``ORACLE_OPENAI_MODEL``. The static prompt part goes first as the system message, so
providers with automatic prefix caching reuse it.
"""

from __future__ import annotations

from typing import Any

from oracle_service.backends.llm import Completion, LLMLink, retry_after_seconds
from oracle_service.budget import Usage
from oracle_service.errors import LLMError, LLMRateLimited, LLMRejected, LLMTimeout


class OpenAICompatLink(LLMLink):
    name = "openai"

    @property
    def model(self) -> str:
        return f"openai:{self.model_name}"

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
            )
        except openai.APITimeoutError as exc:
            raise LLMTimeout(str(exc)) from exc
        except openai.APIStatusError as exc:
            status = exc.status_code
            message = f"HTTP {status}: {exc.message}"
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
