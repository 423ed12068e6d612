"""Structured answers of the ``openai`` link (``ORACLE_LLM_STRUCTURED``): what it asks for.

The prompt is sent unchanged; a mode other than ``off`` adds one constraint to the request, so
that the server can only answer ``{"action": "<one of the five action names>"}``:

* ``json_schema``: the OpenAI API's ``response_format: {"type": "json_schema", "json_schema":
  {"name", "strict": true, "schema"}}`` (OpenAI, vLLM, llama.cpp's ``llama-server``);
* ``json_object``: ``response_format: {"type": "json_object", "schema": ...}``, the form
  llama-cpp-python's server takes (it refuses ``json_schema``: a 500);
* ``grammar``: a GBNF grammar in the request's top-level ``grammar`` field (llama.cpp's servers),
  sent through the SDK's ``extra_body``.

The answer is read by :func:`oracle_service.domain.parsing.parse_structured_action`; the prompt's
own ``Final decision:`` line is the fallback. A mode is part of the teacher's identity: the link's
model is ``openai:<model>+<mode>`` (``openai:<model>`` when off), so the answers of each mode have
their own cache keys, single-flight, and distillation-log ``model``.
"""

from __future__ import annotations

from typing import Any, Literal, get_args

from oracle_service.contract.schemas import ACTION_NAMES

StructuredMode = Literal["off", "json_schema", "json_object", "grammar"]
STRUCTURED_MODES: tuple[StructuredMode, ...] = get_args(StructuredMode)

#: The one answer a structured request allows: an object whose ``action`` is an action name.
ACTION_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {"action": {"type": "string", "enum": list(ACTION_NAMES)}},
    "required": ["action"],
    "additionalProperties": False,
}
SCHEMA_NAME = "driving_decision"

#: The same answer as a GBNF grammar. One optional space where JSON allows whitespace, not a
#: run of it: a small model held to a grammar that allows unbounded whitespace can spend its
#: whole token allowance on blanks.
ACTION_GRAMMAR = (
    'root ::= "{" ws "\\"action\\"" ws ":" ws action ws "}"\n'
    "action ::= " + " | ".join(f'"\\"{name}\\""' for name in ACTION_NAMES) + "\n"
    'ws ::= " "?\n'
)


def model_id(model_name: str, mode: StructuredMode) -> str:
    """The model the ``openai`` link's answers are recorded under: ``openai:<model>``, with
    ``+<mode>`` when the answers are structured."""
    base = f"openai:{model_name}"
    return base if mode == "off" else f"{base}+{mode}"


def request_fields(mode: StructuredMode) -> dict[str, Any]:
    """The keyword arguments of ``chat.completions.create`` that ask for a structured answer."""
    if mode == "off":
        return {}
    if mode == "json_schema":
        spec = {"name": SCHEMA_NAME, "strict": True, "schema": ACTION_SCHEMA}
        return {"response_format": {"type": "json_schema", "json_schema": spec}}
    if mode == "json_object":
        return {"response_format": {"type": "json_object", "schema": ACTION_SCHEMA}}
    if mode == "grammar":
        return {"extra_body": {"grammar": ACTION_GRAMMAR}}
    raise ValueError(f"unknown structured-answer mode {mode!r}; expected one of {STRUCTURED_MODES}")


__all__ = [
    "ACTION_GRAMMAR",
    "ACTION_SCHEMA",
    "STRUCTURED_MODES",
    "StructuredMode",
    "model_id",
    "request_fields",
]
