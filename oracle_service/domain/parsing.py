"""LLM answer text → :class:`~oracle_service.contract.schemas.Action`.

The prompts ask for ``Final decision: <final decision>``. :func:`parse_action` reads:

* **Decision lines.** A line is a decision line when ``final decision`` (any case, ``_`` or
  ``-`` allowed between the words) either starts it, after markdown / list decoration and at
  most a few lead-in words (``so``, ``thus``, ``therefore``, ``hence``, ``my``, ``the``,
  ``our``), or is followed by a separator (``:``, ``=``, ``-``, ``–``, ``—``, ``->``, ``→``),
  e.g. ``**Final decision:** slower.``, ``final decision - 'LANE_LEFT'``,
  ``Therefore, my final decision: IDLE``, ``The final decision is FASTER``. The **last**
  decision line wins. When nothing follows the label, the next non-blank line holds the value
  (``**Final decision:**`` on a line of its own).
* **The value** is what follows the label once separators, ``is``, markdown emphasis, quotes,
  backticks, brackets and angle brackets are stripped. It must *start* with an action name;
  the rest of the line may explain it but must not name a different action
  (``SLOWER (not FASTER)`` and ``LANE_LEFT or IDLE`` are refused as ambiguous).
* **A bare answer**: the whole text, decoration aside, is exactly one action name (``SLOWER``).

Action names are matched case-insensitively with ``_``, ``-``, a space or nothing between the
words (``LANE_LEFT``, ``lane left``, ``Lane-Left``, ``laneleft``). Two synonyms are accepted, the
meanings the prompts themselves give: ``ACCELERATE`` = FASTER and ``DECELERATE`` = SLOWER. No
other guessing: numbers, prose without an action name, an unknown word or the unfilled
``<final decision>`` placeholder raise :class:`~oracle_service.errors.UnparsableAnswer`, whose
message quotes the offending text (truncated).

A **structured answer** (``ORACLE_LLM_STRUCTURED``, :mod:`oracle_service.links.structured`)
is read by :func:`parse_structured_action`, strictly: the whole text is one JSON object
(whitespace around it, as JSON allows, but no code fence or prose) whose ``action`` member is
exactly one of the five names (case and spelling as the schema's enum: a server that honoured
the constraint cannot write anything else). Other members are ignored. Anything else raises
:class:`~oracle_service.errors.UnparsableAnswer`, and the link reads the text with
:func:`parse_action` instead: a server that ignored the constraint still ends with the prompt's
``Final decision:`` line.
"""

from __future__ import annotations

import json
import re
from typing import NamedTuple

from oracle_service.contract.schemas import Action
from oracle_service.errors import UnparsableAnswer

RATIONALE_MAX_CHARS = 2000
QUOTE_MAX_CHARS = 120

_SYNONYMS = {"ACCELERATE": Action.FASTER, "DECELERATE": Action.SLOWER}

# re.ASCII: no Unicode case folding ("ſlower" is not "slower"). Names end at a letter or digit
# only, not at "_", so that markdown's "__SLOWER__" still reads as SLOWER.
_FLAGS = re.IGNORECASE | re.ASCII
_ACTION = re.compile(
    r"(?<![a-z0-9])(lane[ \t_-]*left|lane[ \t_-]*right|idle|faster|slower|accelerate|decelerate)"
    r"(?![a-z0-9])",
    _FLAGS,
)
_LABEL = re.compile(r"(?<![a-z0-9])final[ \t_-]*decision(?![a-z0-9])", _FLAGS)
_LEAD_IN = re.compile(r"[\W_\d]*(?:(?:so|thus|therefore|hence|my|the|our)\b[\W_]*)*", _FLAGS)
_SEPARATOR = re.compile(r"[\s*_`'\"]*(?::|=|->|→|-|–|—)")
# What may sit between the label and the value: separators, emphasis, quotes, brackets, "is".
_DECORATION = re.compile(r"(?:[\s*_`'\"<>\[\](){}:=→\-–—.,]|\bis\b)+", _FLAGS)
_BARE = re.compile(r"[\s*_`'\"<>\[\](){}.!]*(\w[\w \t-]*?)[\s*_`'\"<>\[\](){}.!]*", _FLAGS)


class _Decision(NamedTuple):
    start: int  # offset of the decision line in the text
    value: str  # what follows the label (or the next non-blank line), decoration stripped
    line: str  # the decision line as written, for error messages


def _canonical(token: str) -> Action:
    name = re.sub(r"[ \t_-]+", "", token).upper()
    name = {"LANELEFT": "LANE_LEFT", "LANERIGHT": "LANE_RIGHT"}.get(name, name)
    return _SYNONYMS.get(name) or Action[name]


def _quote(text: str, limit: int = QUOTE_MAX_CHARS) -> str:
    text = text.strip()
    return repr(text if len(text) <= limit else text[: limit - 1] + "…")


def _strip_decoration(text: str) -> str:
    match = _DECORATION.match(text)
    return (text[match.end() :] if match else text).strip()


def _last_decision(text: str) -> _Decision | None:
    lines = text.splitlines(keepends=True)
    offsets = []
    position = 0
    for line in lines:
        offsets.append(position)
        position += len(line)
    for index in range(len(lines) - 1, -1, -1):
        line = lines[index]
        match = _LABEL.search(line)
        if match is None:
            continue
        prefix, suffix = line[: match.start()], line[match.end() :]
        if not (_LEAD_IN.fullmatch(prefix) or _SEPARATOR.match(suffix)):
            continue  # prose that mentions a final decision ("this final decision is safe")
        value = _strip_decoration(suffix)
        if not value:
            following = (rest.strip() for rest in lines[index + 1 :])
            value = _strip_decoration(next((rest for rest in following if rest), ""))
        return _Decision(offsets[index], value, line.strip())
    return None


def parse_action(text: str) -> Action:
    """The action ``text`` decides on; :class:`UnparsableAnswer` when it names none clearly."""
    decision = _last_decision(text)
    if decision is None:
        bare = _BARE.fullmatch(text)
        if bare is not None and _ACTION.fullmatch(bare.group(1)):
            return _canonical(bare.group(1))
        raise UnparsableAnswer(
            f"no 'Final decision: <action>' line and not a bare action name in {_quote(text)}",
            text,
        )
    value, line = decision.value, decision.line
    if not value:
        raise UnparsableAnswer(f"the decision line {_quote(line)} names no action", text)
    if _LABEL.match(value):
        raise UnparsableAnswer(
            f"the '<final decision>' placeholder was left unfilled in {_quote(line)}", text
        )
    first = _ACTION.match(value)
    if first is None:
        word = value.split()[0] if value.split() else value
        raise UnparsableAnswer(
            f"unknown action {_quote(word, 40)} in decision line {_quote(line)}; expected one of "
            f"{', '.join(a.name for a in Action)}",
            text,
        )
    action = _canonical(first.group(1))
    others = {_canonical(m.group(1)) for m in _ACTION.finditer(value, first.end())} - {action}
    if others:
        names = ", ".join(sorted(a.name for a in {action, *others}))
        raise UnparsableAnswer(
            f"the decision line {_quote(line)} names different actions ({names})", text
        )
    return action


def parse_structured_action(text: str) -> Action:
    """The action of a structured answer ``{"action": "<name>"}``; :class:`UnparsableAnswer`
    when ``text`` is not exactly such a JSON object (see the module docstring)."""
    try:
        value = json.loads(text)
    except (ValueError, RecursionError):  # RecursionError: nested too deep to be an answer
        raise UnparsableAnswer(f"not a JSON object: {_quote(text)}", text) from None
    if not isinstance(value, dict):
        raise UnparsableAnswer(f"not a JSON object: {_quote(text)}", text)
    if "action" not in value:
        raise UnparsableAnswer(f"no 'action' member in {_quote(text)}", text)
    action = value["action"]
    if not isinstance(action, str) or action not in Action.__members__:
        shown = _quote(action, 40) if isinstance(action, str) else type(action).__name__
        names = ", ".join(a.name for a in Action)
        raise UnparsableAnswer(
            f"the answer's action {shown} is not one of {names} in {_quote(text)}", text
        )
    return Action[action]


def extract_rationale(text: str) -> str | None:
    """The text before the last decision line, stripped and truncated; None when there is none."""
    decision = _last_decision(text)
    if decision is None:
        return None
    rationale = text[: decision.start].strip()
    if not rationale:
        return None
    if len(rationale) > RATIONALE_MAX_CHARS:
        rationale = rationale[: RATIONALE_MAX_CHARS - 1].rstrip() + "…"
    return rationale


__all__ = ["extract_rationale", "parse_action", "parse_structured_action"]
