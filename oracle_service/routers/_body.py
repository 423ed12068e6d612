"""Request bodies validated straight from JSON bytes on the hot routes.

``Model.model_validate_json`` parses and validates in pydantic-core in one pass, where FastAPI's
default path decodes with ``json.loads`` first and validates the Python objects after; on a
cached answer that difference is a large share of the request. Errors keep FastAPI's shape
(``loc`` starts with ``"body"``) and go through the app's 422 handler.
"""

from __future__ import annotations

from typing import Any, TypeVar

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError

from oracle_service.schemas import batch_too_large

M = TypeVar("M", bound=BaseModel)


async def read_body(request: Request, model: type[M]) -> M:
    body = await request.body()
    try:
        return model.model_validate_json(body)
    except ValidationError as exc:
        too_large = batch_too_large(exc.errors(include_url=False))
        if too_large is not None:
            raise too_large from None
        errors = [
            {**error, "loc": ("body", *error["loc"])} for error in exc.errors(include_url=False)
        ]
        raise RequestValidationError(errors) from None


def body_schema(model: type[BaseModel]) -> dict[str, Any]:
    """``openapi_extra`` declaring ``model`` as the route's JSON body (for /docs and fuzzers).

    Nested models are referenced under ``#/components/schemas``, where the routes that take them
    as ordinary parameters (``/prompt`` takes an Observation) have registered them.
    """
    schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
    schema.pop("$defs", None)
    return {
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": schema}},
        }
    }
