"""Exceptions of the oracle service.

::

    OracleError
    ├── BackendUnavailable      no link of the answer chain could answer (HTTP 503)
    ├── BudgetExhausted         the shared LLM budget cannot cover a call (the link passes)
    ├── ConfigError             a bad setting or chain (HTTP 422 on PUT /backend)
    ├── StorageFull             the disk under the cache directory is full (HTTP 507)
    └── LLMError                a failed LLM call; the link passes with ``fallback: true``
        ├── LLMTimeout          no answer within the per-call timeout (retried)
        ├── LLMRateLimited      429 / 529 overloaded (retried after ``retry_after``)
        ├── LLMRejected         4xx: the request itself is wrong (bad key, model); not retried
        └── UnparsableAnswer    the answer names no action in the required format

Domain code raises these; ``oracle_service.app`` maps the few that reach HTTP to status codes.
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


class ModelRefused(Exception):
    """A surrogate model file this oracle cannot serve; the message says why."""
