"""The distillation log: every LLM answer, appended as one JSON line, for the surrogate.

File: ``<cache dir>/distill/llm-answers.jsonl``. One :class:`LogRecord` per line::

    {"ts": 1765670000.1, "prompt_id": "sha256:…", "model": "claude:claude-sonnet-5-5",
     "variant": "full", "observation": {…the request as the oracle read it…}, "action": 4,
     "label": "SLOWER", "rationale": "…", "usage": {"input_tokens": …, "output_tokens": …,
     "cache_write_tokens": …, "cache_read_tokens": …}, "cost_usd": 0.0021}

:class:`LogRecord` is the one schema of a line: the service writes it (the LLM links, through
:meth:`DistillationLog.append`) and every reader reads it back through
:meth:`DistillationLog.records`, which validates each line against it as the service validates
a request body (strictly, :class:`~oracle_service.contract.schemas.Observation` included). A reader
therefore sees the observation as the service read it: ``lanes_count`` may be ``null`` and means
the env's default (:attr:`Observation.road_lanes`, as the service's own features and scene use).

A line that is not such a record (not UTF-8, not JSON, nested past the parser's depth limit,
not an object, a field missing or invalid, an observation the wire contract refuses) is
skipped and counted in a :class:`Skipped`, never raised: the readers report the count once
per read (the distiller in its round's line, decision and state; ``surrogate.refit`` once per
run). A torn last line (a crash mid-write) ends the read: it is not counted, and the next read
starts there.

Appends take an exclusive ``flock`` and write one line with ``O_APPEND``, so several oracle
processes on one cache directory never interleave lines. ``surrogate.refit`` reads it, and so
does the distiller (``surrogate.distill``), which follows it by byte offset. A line refused by a
full disk is lost (the answer still counts), counted and logged at most once a minute.

Replicas on one Redis (``ORACLE_STORE``) keep this file, on a volume they all mount as their
cache directory: the lock and the one ``write`` of a whole line keep lines whole whatever the
number of writers on a local filesystem, and the readers keep following it by byte offset
(README, "Label jobs, the teacher's queue and the distillation log", says why this and
not a Redis stream).
"""

from __future__ import annotations

import fcntl
import logging
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from oracle_service.contract.schemas import ACTION_NAMES, ActionName, Observation, PromptVariant
from oracle_service.storage import DiskFullNotice, is_disk_full

log = logging.getLogger(__name__)

_REASON_CHARS = 200  # a skipped line's reason is cut here (it never quotes the line)


class TokenUsage(BaseModel):
    """The tokens an answer took, as the provider reported them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    input_tokens: int = Field(ge=0)
    output_tokens: int = Field(ge=0)
    cache_write_tokens: int = Field(ge=0)
    cache_read_tokens: int = Field(ge=0)


class LogRecord(BaseModel):
    """One LLM answer, one line of the log: what the service writes and its readers read."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    ts: float = Field(
        default_factory=time.time, ge=0.0, allow_inf_nan=False, description="[s, Unix time]"
    )
    prompt_id: str = Field(min_length=1, description="the answer cache's key of the prompt")
    model: str = Field(min_length=1, description='the teacher, e.g. "claude:claude-sonnet-5-5"')
    variant: PromptVariant = Field(description="the prompt variant (the observation's prompt)")
    observation: Observation = Field(description="the request as the service read it")
    action: int = Field(ge=0, lt=len(ACTION_NAMES), description="DiscreteMetaAction index")
    label: ActionName = Field(description="the action's name")
    rationale: str | None = Field(description="the teacher's reasoning, if it gave one")
    usage: TokenUsage
    cost_usd: float = Field(ge=0.0, allow_inf_nan=False, description="[USD] at the price paid")

    @model_validator(mode="after")
    def _check_agreement(self) -> LogRecord:
        if self.label != ACTION_NAMES[self.action]:
            raise ValueError(
                f"label {self.label!r} is not the name of action {self.action} "
                f"({ACTION_NAMES[self.action]!r})"
            )
        if self.variant != self.observation.prompt:
            raise ValueError(
                f"variant {self.variant!r} is not the observation's prompt "
                f"{self.observation.prompt!r}"
            )
        return self


@dataclass
class Skipped:
    """The bad lines a read skipped: how many, where the first one ends and why, and where the
    last one ends (a read whose last lines are bad has read up to there)."""

    count: int = 0
    first: str | None = None  # "the line ending at byte N: <reason>"
    last_end: int = 0  # [bytes] the offset just past the last bad line

    def add(self, end: int, reason: str) -> None:
        self.count += 1
        self.last_end = max(self.last_end, end)
        if self.first is None:
            self.first = f"the line ending at byte {end}: {reason[:_REASON_CHARS]}"

    def __str__(self) -> str:
        lines = "line" if self.count == 1 else "lines"
        return f"{self.count} bad {lines} skipped" + (f" ({self.first})" if self.first else "")


def _reason(exc: ValidationError) -> str:
    """What is wrong with a line, from its first validation error (never quoting the line)."""
    errors = exc.errors(include_url=False, include_input=False, include_context=False)
    if not errors:
        return str(exc)
    first = errors[0]
    where = ".".join(str(part) for part in first.get("loc", ()))
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{where + ': ' if where else ''}{first['msg']}{more}"


class DistillationLog:
    RELATIVE_PATH = Path("distill") / "llm-answers.jsonl"

    def __init__(self, cache_dir: Path) -> None:
        self.path = Path(cache_dir) / self.RELATIVE_PATH
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.full_disk = DiskFullNotice(f"lines of the distillation log {self.path}", log)

    @classmethod
    def reading(cls, path: Path) -> DistillationLog:
        """A log to read at ``path`` (the file itself), creating nothing."""
        log = cls.__new__(cls)
        log.path = Path(path)
        log.full_disk = DiskFullNotice(
            f"lines of the distillation log {path}", logging.getLogger(__name__)
        )
        return log

    def append(self, record: LogRecord) -> None:
        """Write ``record`` as one whole line; a failed write is logged, never raised."""
        line = (record.model_dump_json() + "\n").encode()
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
                os.write(fd, line)
            finally:
                os.close(fd)  # closing releases the lock
        except OSError as exc:  # the answer still counts; only the log line is lost
            if is_disk_full(exc):
                self.full_disk.lost_write(exc)
            else:
                log.error("could not append to the distillation log %s: %s", self.path, exc)

    def __iter__(self) -> Iterator[LogRecord]:
        """Every valid complete record; bad lines and a torn last line are skipped."""
        for _, record in self.records():
            yield record

    def records(
        self, start: int = 0, skipped: Skipped | None = None
    ) -> Iterator[tuple[int, LogRecord]]:
        """``(end, record)`` for every valid complete record from byte ``start`` (a line
        boundary, such as an ``end`` given before), ``end`` being the byte offset just past its
        line. Reading stops before a torn last line, so ``end`` of the last record is where the
        next read starts. A bad line is skipped and counted in ``skipped`` (see the module's
        docstring); nothing is logged per line."""
        if not self.path.exists():
            return
        with self.path.open("rb") as f:
            f.seek(start)
            end = start
            for raw in f:
                if not raw.endswith(b"\n"):
                    break
                end += len(raw)
                try:
                    record = LogRecord.model_validate_json(raw, strict=True)
                except ValidationError as exc:
                    reason = _reason(exc)
                except (ValueError, RecursionError) as exc:  # whatever else a validator raises
                    reason = f"{type(exc).__name__}: {exc}"
                else:
                    yield end, record
                    continue
                if skipped is not None:
                    skipped.add(end, reason)
