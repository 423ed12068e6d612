"""What a fake LLM answers and how its text is counted in tokens.

Token counts are deterministic: a text of ``n`` characters is ``ceil(n / 4)`` tokens
(:func:`count_tokens`), and an answer cut at ``max_tokens`` keeps its first ``4 * max_tokens``
characters (:func:`truncate`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

AnswerFn = Callable[[str, str], str]
"""``(system_text, user_text) -> answer text``."""

DEFAULT_ANSWER = "The lead vehicle is close.\nFinal decision: IDLE"
GARBAGE_ANSWER = "I think it depends."


def count_tokens(text: str) -> int:
    """Deterministic token estimate: ``ceil(len(text) / 4)`` (0 for an empty text)."""
    return math.ceil(len(text) / 4)


def truncate(text: str, max_tokens: int) -> tuple[str, bool]:
    """``text`` cut to ``max_tokens`` tokens (4 characters each), and whether it was cut."""
    limit = 4 * max_tokens
    if len(text) <= limit:
        return text, False
    return text[:limit], True
