"""The Messages API request as the fake reads it: validation, prompt texts, cache breakpoints.

:func:`parse_prompt` refuses what the real API refuses (with the real messages' wording, as
:class:`InvalidRequest`) and splits the prompt into countable :class:`Segment` s, marking the
ones that carry a ``cache_control`` breakpoint.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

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


class InvalidRequest(ValueError):
    """A request the real API would refuse with 400 ``invalid_request_error``."""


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
