"""Exceptions of the trainer.

::

    TrainerError
    ├── OracleRequestFailed     a request to the oracle got no usable answer
    │   ├── OracleUnavailable   no answer after the retries: down, overloaded or timing out
    │   └── OracleRejected      the oracle answered 4xx: the request itself is wrong
    ├── OracleMissed            a shaped step got no recommendation and the oracle is required
    ├── RunError                a run directory that cannot be evaluated (also a ValueError)
    └── DemoStepFailed          a stage of ``python -m trainer.demo`` failed

Library code raises these; the ``main()`` of each command turns them into an exit status and
one line on stderr. The oracle service has its own tree (``oracle_service.errors``, rooted at
``OracleError``); no class name is shared between the two.
"""

from __future__ import annotations

from typing import Any


class TrainerError(Exception):
    """Base class of every error the trainer raises on purpose."""


class OracleRequestFailed(TrainerError):
    """The oracle could not be asked, or it refused the request."""


class OracleUnavailable(OracleRequestFailed):
    """No answer after the retries: down, overloaded or timing out."""


class OracleRejected(OracleRequestFailed):
    """The oracle answered 4xx: the request is wrong (bad observation, missing key, ...)."""

    def __init__(self, status: int, detail: Any) -> None:
        super().__init__(f"oracle refused the request with {status}: {detail}")
        self.status = status
        self.detail = detail


class OracleMissed(TrainerError, RuntimeError):
    """The oracle gave no answer for a step and ``required`` was set."""


class RunError(TrainerError, ValueError):
    """A run directory that cannot be evaluated (missing files, wrong env or shaping)."""


class DemoStepFailed(TrainerError):
    """A stage of the demo (a training, the evaluation, a surrogate step) failed."""


__all__ = [
    "DemoStepFailed",
    "OracleMissed",
    "OracleRejected",
    "OracleRequestFailed",
    "OracleUnavailable",
    "RunError",
    "TrainerError",
]
