"""The contract's rules for a request body, as one function of its bytes: a leading BOM skipped,
validated strictly as the route's model, refused with 413, 400 or 422.

The routes call it (:mod:`oracle_service.http.routers._route` reads a body and says the rules
in full), and so does the label worker process (:mod:`oracle_service.jobs.worker`) on a big
``POST /label`` body: the rules are the contract's, so that the jobs need nothing of the HTTP
layer."""

from __future__ import annotations

from typing import TypeVar

from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError

from oracle_service.contract.schemas import batch_too_large
from oracle_service.errors import BodyNotUTF8

M = TypeVar("M", bound=BaseModel)
_BOM = b"\xef\xbb\xbf"

#: [bytes] Bodies larger than this are validated off the event loop (a worker thread; a
#: ``POST /label`` body, the label worker's process), so that the loop keeps answering the hot
#: routes meanwhile.
OFF_LOOP_BYTES = 256 * 1024


def validate_body(body: bytes, model: type[M]) -> M:
    """``body`` as ``model``: a leading BOM skipped, validated strictly; refusals raise
    ``BatchTooLarge`` (413), ``BodyNotUTF8`` (400) or ``RequestValidationError`` (422)."""
    skipped = 0
    if body.startswith(_BOM):
        body, skipped = body[3:], len(_BOM)
    try:
        return model.model_validate_json(body, strict=True)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        too_large = batch_too_large(errors)
        if too_large is not None:
            raise too_large from None
        if errors[0]["type"] == "json_invalid":
            try:
                body.decode()
            except UnicodeDecodeError as bad:
                raise BodyNotUTF8(
                    f"byte {bad.start + skipped} is {body[bad.start : bad.start + 1]!r}"
                ) from None
        located = [{**error, "loc": ("body", *error["loc"])} for error in errors]
        raise RequestValidationError(located) from None
