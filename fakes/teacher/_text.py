"""The pieces the prompt readers share: number patterns, line helpers, the last action, the
prompt variant and the per-lane collection (:mod:`fakes.teacher.parse` and
:mod:`fakes.teacher.parse_roundabout`)."""

from __future__ import annotations

import re
from typing import TypeVar

from fakes.teacher.scene import ACTION_NAMES, INF, Variant

_T = TypeVar("_T")

_NUM = r"\d+(?:\.\d+)?"
_SIGNED = r"[+-]?\d+(?:\.\d+)?"
_ACTIONS = "|".join(ACTION_NAMES)
_FLAGS = re.IGNORECASE

_LAST_FULL = re.compile(
    rf"Your last action was (?:none \(this is the first decision\)|'({_ACTIONS})')", _FLAGS
)
_LAST_MIN = re.compile(rf"^Last action: (?:none \(first decision\)|({_ACTIONS}))\.", _FLAGS)


def _lines(text: str) -> list[str]:
    return [line.strip() for line in text.splitlines() if line.strip()]


def _quote(line: str, limit: int = 100) -> str:
    return repr(line if len(line) <= limit else line[:limit] + "...")


def _find(lines: list[str], pattern: re.Pattern[str], what: str) -> re.Match[str]:
    for line in lines:
        match = pattern.match(line)
        if match:
            return match
    raise ValueError(f"prompt has no {what} line")


def _last_action(text: str, minimal: bool) -> str | None:
    if minimal:
        match = next((m for line in _lines(text) if (m := _LAST_MIN.match(line))), None)
    else:
        match = _LAST_FULL.search(text)
    if match is None:
        raise ValueError("prompt does not say the last action ('Your last action was ...')")
    return match.group(1).upper() if match.group(1) else None


def _variant(text: str, minimal: bool) -> Variant:
    if minimal:
        return "minimal"
    return "full" if "Attention points:" in text else "no_verification"


def _time(text: str) -> float:
    """``"1.2 s"`` → 1.2; ``"n/a (standing still)"`` → inf."""
    return INF if text.lower().startswith("n/a") else float(text.split()[0])


def _lane_count(n: int, ego: int) -> None:
    if n < 1:
        raise ValueError(f"prompt says the road has {n} lanes")
    if not 0 <= ego < n:
        raise ValueError(f"prompt puts the ego in Lane-{ego} of a {n}-lane road")


def _collect(found: dict[int, _T], n: int, where: str) -> list[_T]:
    """The per-lane parts in lane order; ``ValueError`` for a lane missing or beyond the road."""
    missing = [i for i in range(n) if i not in found]
    if missing:
        raise ValueError(f"prompt has no lane info for {where} Lane-{missing[0]}")
    extra = sorted(set(found) - set(range(n)))
    if extra:
        raise ValueError(f"prompt has lane info for Lane-{extra[0]} beyond its {n} lanes")
    return [found[i] for i in range(n)]
