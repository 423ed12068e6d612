"""Exceptions of the surrogate package (dataset, fit, refit, distill).

::

    SurrogateError              base of every error surrogate/ raises on purpose
    ├── DatasetUnreadable       a dataset or distillation log is missing, unreadable or empty
    ├── DatasetMismatch         ``<out>.parts/`` was made with other settings than this run's
    ├── LabelingFailed          a ``/label`` job failed, or observations came back unlabeled
    └── DistillerStateMismatch  the distiller's state is unreadable or follows another log

Errors of the oracle's HTTP client (``trainer.client``) pass through as the trainer raises
them (``trainer.errors.OracleRequestFailed`` and its subclasses); input checks of the
configuration dataclasses raise ``ValueError`` naming the bad value. The ``main()`` of each
command turns these into a message and an exit status.
"""

from __future__ import annotations


class SurrogateError(Exception):
    """Base class of every error the surrogate package raises on purpose."""


class DatasetUnreadable(SurrogateError):
    """A dataset (or refit's distillation log) is missing, not Parquet, lacks required
    columns, or holds no rows to fit."""


class DatasetMismatch(SurrogateError):
    """The parts folder of ``--out`` belongs to a dataset made with other settings."""


class LabelingFailed(SurrogateError):
    """The oracle's label jobs did not label every observation of a chunk."""


class DistillerStateMismatch(SurrogateError):
    """The distiller's state file is unreadable, or was written following another
    distillation log than the one it is given."""
