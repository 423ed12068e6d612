"""The teacher's labels in the oracle's distillation log, each with where its line ends.

The log (:mod:`oracle_service.distill`) only grows, so a byte offset says which labels a fit
used: those whose line ends at or before it. The distiller keeps such offsets in its state and
reads only what came after them to count new labels. Lines are read by the log's own reader
(:meth:`~oracle_service.distill.DistillationLog.records`), against the schema the oracle writes
them with: a label is a valid :class:`~oracle_service.distill.LogRecord`, its observation as
the oracle read it; a bad line is skipped and counted (:attr:`Read.skipped`), never raised. A
log replaced by another one (its first line changed, or it is shorter than an offset read
before) is refused with :class:`~surrogate.errors.DistillerStateMismatch` rather than silently
misread.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from oracle_service.contract.schemas import Observation
from oracle_service.distill import DistillationLog, LogRecord, Skipped
from surrogate.errors import DistillerStateMismatch
from surrogate.refit import canonical, is_label


@dataclass(frozen=True)
class Label:
    """One answer of the teacher, as the oracle logged it."""

    end: int  # [bytes] offset just past its line in the log
    record: LogRecord  # the log record, validated

    @property
    def ts(self) -> float:
        """[s, Unix time] when the oracle logged it."""
        return self.record.ts

    @property
    def observation(self) -> Observation:
        return self.record.observation

    @property
    def action(self) -> int:
        return self.record.action

    @cached_property
    def key(self) -> str:
        """The observation in one spelling: two labels of one observation share it."""
        return canonical(self.record.observation)


@dataclass(frozen=True)
class Read:
    """What one read of the log found after its start offset."""

    labels: list[Label]  # the teacher's, in log order
    end: int  # [bytes] where the complete lines read end (where the next read starts)
    skipped: Skipped = field(default_factory=Skipped)  # the bad lines passed over


def read_labels(path: Path, teacher: str | None, start: int = 0) -> Read:
    """The labels of ``teacher`` (every model when ``None``) after byte ``start``, in log
    order, where the complete lines read end, and the bad lines skipped on the way."""
    labels: list[Label] = []
    skipped = Skipped()
    end = start
    for end, record in DistillationLog.reading(path).records(start, skipped):
        if is_label(record, teacher):
            labels.append(Label(end, record))
    return Read(labels, max(end, skipped.last_end), skipped)


def head(path: Path) -> str | None:
    """sha256 of the log's first complete line: the identity of a log that only grows
    (``None`` while it has no complete line)."""
    if not path.is_file():
        return None
    with path.open("rb") as f:
        first = f.readline()
    if not first.endswith(b"\n"):
        return None
    return "sha256:" + hashlib.sha256(first).hexdigest()


def check_same_log(path: Path, expected_head: str | None, offset: int, state_file: Path) -> None:
    """Raise :class:`DistillerStateMismatch` when the log at ``path`` is not the one the
    state in ``state_file`` (first line ``expected_head``, read up to ``offset``) followed."""
    size = path.stat().st_size if path.is_file() else 0
    found = head(path)
    if (expected_head is not None and found != expected_head) or size < offset:
        raise DistillerStateMismatch(
            f"{state_file} was written following another distillation log than {path} "
            f"(its first line differs, or the log is shorter than the {offset} bytes read "
            "before): move that state file away to start over on this log"
        )
