"""Constrained answers of the fake OpenAI-compatible server: the constraint a chat request
carries and the answer it allows.

A request may constrain its answer three ways, as OpenAI-compatible servers take them:
``response_format: {"type": "json_schema", "json_schema": {"name", "schema", "strict"?}}``
(OpenAI, vLLM, llama.cpp's ``llama-server``), ``response_format: {"type": "json_object",
"schema"?}`` (llama-cpp-python's server; without ``schema``, plain JSON mode) and a top-level
GBNF ``grammar`` string (llama.cpp's servers). The fake models no general constrained decoding:
it knows the one shape the oracle asks for, an object whose ``action`` is one of an enum, and
answers ``{"action": "<value>"}`` with the value its answer text names last (the first value
when it names none, as a model held to the enum must still write one). A grammar's values are
its quoted literals (``"\\"IDLE\\""``). JSON mode without a schema wraps the free answer:
``{"answer": "<text>"}``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any

SERVERS = ("generic", "llama-cpp-python")
"""What a fake takes: ``generic`` every form above; ``llama-cpp-python`` refuses ``json_schema``
with a 500, as that server does (its request validation errors are 500s)."""

_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_GRAMMAR_LITERAL = re.compile(r'"\\"([A-Za-z0-9_]+)\\""')


class Refused(ValueError):
    """A constraint the server refuses: ``status`` is the HTTP status it answers with."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class Constraint:
    kind: str  # "json_schema", "json_object" or "grammar"
    values: tuple[str, ...] | None  # the action enum; None: JSON mode without a schema


def _enum(schema: Any, where: str) -> tuple[str, ...]:
    if not isinstance(schema, dict):
        raise Refused(400, f"{where}: expected a JSON Schema object")
    properties = schema.get("properties") if schema.get("type") == "object" else None
    action = properties.get("action") if isinstance(properties, dict) else None
    values = action.get("enum") if isinstance(action, dict) else None
    if not (isinstance(values, list) and values and all(isinstance(v, str) for v in values)):
        raise Refused(
            400,
            f"{where}: the fake constrains only an object whose `action` is a string enum, "
            f"got {json.dumps(schema)[:200]}",
        )
    return tuple(values)


def constraint_of(body: dict[str, Any], server: str = "generic") -> Constraint | None:
    """The constraint of a validated chat request, or None; :class:`Refused` for one the
    server would not take."""
    fmt = body.get("response_format")
    grammar = body.get("grammar")
    if grammar is not None and not isinstance(grammar, str):
        raise Refused(400, f"grammar: expected a GBNF string, got {type(grammar).__name__}")
    if fmt is not None:
        if grammar is not None:
            raise Refused(400, "either response_format or grammar can be given, not both")
        if not isinstance(fmt, dict) or not isinstance(fmt.get("type"), str):
            raise Refused(400, "response_format: expected an object with a 'type'")
        kind = fmt["type"]
        if server == "llama-cpp-python" and kind not in ("text", "json_object"):
            raise Refused(
                500,
                f"request validation failed: response_format.type must be 'text' or "
                f"'json_object', not {kind!r}",
            )
        if kind == "text":
            return None
        if kind == "json_object":
            schema = fmt.get("schema")
            values = None if schema is None else _enum(schema, "response_format.schema")
            return Constraint("json_object", values)
        if kind == "json_schema":
            spec = fmt.get("json_schema")
            if not isinstance(spec, dict):
                raise Refused(400, "response_format.json_schema: required")
            name = spec.get("name")
            if not isinstance(name, str) or not _NAME.match(name):
                raise Refused(400, f"response_format.json_schema.name: invalid {name!r}")
            schema = spec.get("schema")
            if spec.get("strict") is True and (
                not isinstance(schema, dict) or schema.get("additionalProperties") is not False
            ):
                raise Refused(
                    400,
                    "response_format.json_schema.schema: 'additionalProperties' must be false "
                    "when 'strict' is true",
                )
            return Constraint("json_schema", _enum(schema, "response_format.json_schema.schema"))
        raise Refused(
            400,
            f"response_format.type: expected 'text', 'json_object' or 'json_schema', not {kind!r}",
        )
    if grammar is not None:
        values = tuple(dict.fromkeys(_GRAMMAR_LITERAL.findall(grammar)))
        if not values:
            raise Refused(400, "grammar: the fake found no quoted action literal in it")
        return Constraint("grammar", values)
    return None


def constrained_text(constraint: Constraint, free_text: str) -> str:
    """What a server held to ``constraint`` answers where it would have written ``free_text``."""
    if constraint.values is None:
        return json.dumps({"answer": free_text})
    last, chosen = -1, constraint.values[0]
    for value in constraint.values:
        for match in re.finditer(
            rf"(?<![A-Za-z0-9_]){re.escape(value)}(?![A-Za-z0-9_])", free_text
        ):
            if match.start() > last:
                last, chosen = match.start(), value
    return json.dumps({"action": chosen})


__all__ = ["SERVERS", "Constraint", "Refused", "constrained_text", "constraint_of"]
