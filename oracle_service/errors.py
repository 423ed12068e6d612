"""Exceptions of the oracle service.

::

    OracleError
    ├── BackendUnavailable      no link of the answer chain could answer (HTTP 503)
    ├── BudgetExhausted         the shared LLM budget cannot cover a call (the link passes)
    ├── ConfigError             a bad setting or chain (HTTP 422 on PUT /backend)
    ├── ModelRefused            a surrogate model file the oracle will not serve (HTTP 422 on
    │                           PUT /backend; the link stays unavailable at start)
    ├── StorageFull             the disk under the cache directory is full (HTTP 507)
    ├── StoreUnavailable        the shared store (ORACLE_STORE, Redis) cannot be reached (HTTP
    │   │                       503 on the routes that need it; an LLM link passes, fail closed)
    │   └── StoreRefused        it answers but refuses the write now (full memory, read-only
    │                           replica, ...): the same 503 and fail-closed, said apart
    ├── RequestRefused          a body refused as a whole, before its items are validated
    │   ├── BodyTooLarge        over ORACLE_MAX_BODY_BYTES (HTTP 413)
    │   ├── BatchTooLarge       more items than the body's model takes (HTTP 413)
    │   ├── BodyTimeout         not all there within ORACLE_BODY_TIMEOUT of its head (HTTP 408)
    │   └── BodyNotUTF8         the body is not UTF-8 text, so not JSON (HTTP 400)
    └── LLMError                a failed LLM call; the link passes with ``fallback: true``
        ├── LLMTimeout          no answer within the per-call timeout (retried)
        ├── LLMRateLimited      429 / 529 overloaded (retried after ``retry_after``)
        ├── LLMRejected         4xx: the request itself is wrong (bad key, model); not retried
        └── UnparsableAnswer    the answer names no action in the required format

Domain code raises these; ``oracle_service.http.app`` maps the few that reach HTTP to status codes.
"""

from __future__ import annotations


class OracleError(Exception):
    """Base class of every error the oracle raises on purpose."""


class BackendUnavailable(OracleError):
    def __init__(self, message: str, retry_after: float = 1.0) -> None:
        super().__init__(message)
        self.retry_after = retry_after


class BudgetExhausted(OracleError):
    pass


class ConfigError(OracleError, ValueError):
    pass


class StorageFull(OracleError):
    """A write to the cache directory failed for want of space; retrying after space is freed
    works (nothing half-written is kept)."""


class StoreUnavailable(OracleError):
    """The shared store (``ORACLE_STORE``) did not answer; retrying once it is back works (a
    write that may have been applied is made idempotent by the store's scripts)."""


class StoreRefused(StoreUnavailable):
    """The shared store answered "not now" (``OOM``, ``READONLY``, ``MISCONF``, ...): the
    refused command was not applied (a script stops at it), and retrying once the store takes
    writes again works."""


class LLMError(OracleError):
    """A failed LLM request; ``retryable`` says whether asking again may help."""

    retryable = True


class LLMTimeout(LLMError):
    pass


class LLMRejected(LLMError):
    retryable = False


class LLMRateLimited(LLMError):
    def __init__(self, message: str, retry_after: float | None = None) -> None:
        super().__init__(message)
        self.retry_after = retry_after


class UnparsableAnswer(LLMError, ValueError):
    """The LLM's text names no action in the ``Final decision: <action>`` format."""

    def __init__(self, message: str, text: str = "") -> None:
        super().__init__(message)
        self.text = text


class ModelRefused(OracleError):
    """A surrogate model file this oracle cannot serve; the message says why."""


class RequestRefused(OracleError):
    """A request body refused as a whole (its size or encoding), before it is validated.

    Each one pickles as its constructor's arguments: a big ``POST /label`` body is validated in
    the label worker's process, whose refusals are raised again in the service."""

    _args: tuple[object, ...] = ()

    def __reduce__(self) -> tuple[type[RequestRefused], tuple[object, ...]]:
        return type(self), self._args


class BodyTooLarge(RequestRefused):
    def __init__(self, limit: int) -> None:
        super().__init__(f"request body exceeds the limit of {limit} bytes")
        self.limit = limit
        self._args = (limit,)


class BodyTimeout(RequestRefused):
    """The body did not arrive whole within ``timeout`` [s] of the request's head."""

    def __init__(self, timeout: float) -> None:
        super().__init__(f"request body not complete within {timeout:g} s of its head")
        self.timeout = timeout
        self._args = (timeout,)


class BatchTooLarge(RequestRefused):
    """A batch with more items than ``limit``, found before any item is validated."""

    def __init__(self, count: int | None, limit: int) -> None:
        super().__init__(
            f"a batch of {count if count is not None else 'more than ' + str(limit)} items "
            f"exceeds the limit of {limit}; split it"
        )
        self.count = count
        self.limit = limit
        self._args = (count, limit)


class BodyNotUTF8(RequestRefused):
    def __init__(self, reason: str) -> None:
        super().__init__(f"the request body is not UTF-8 text (JSON must be): {reason}")
        self._args = (reason,)
