"""The ``claude`` link: Anthropic's Messages API through the official async SDK.

A small ``max_tokens``, and the static part of the prompt (basic info, task, rules) as a system
block marked ``cache_control: ephemeral`` so that Anthropic serves it from its prompt cache
after the first call: every later call pays the cache-read rate for it.

No ``temperature``: the thesis asked for 0, but the Messages API version that the 2.x SDK sends
(2026-10-21) refuses every sampling parameter with a 400, and the SDK no longer accepts them.
Repeatability comes from the answer cache instead: one prompt, one answer, asked once.
``ANTHROPIC_BASE_URL`` and ``ANTHROPIC_API_KEY`` are honoured as the SDK does. The SDK's own
retries are off (``max_retries=0``): :mod:`oracle_service.backends.llm` retries, so that every
request that reaches the provider passes through the budget ledger.
"""

from __future__ import annotations

from typing import Any

from oracle_service.backends.llm import Completion, LLMLink, retry_after_seconds
from oracle_service.budget import Usage
from oracle_service.errors import LLMError, LLMRateLimited, LLMRejected, LLMTimeout


class ClaudeLink(LLMLink):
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
