"""The distillation log (``oracle_service.distill``): one schema, one writer, one reader. Lines
stay whole; what the writer writes reads back as the same record, optional fields as the
service reads them; every kind of bad line is skipped and counted, never raised, and the
lines after it are read (issue 27, item 3)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from oracle_service.contract.schemas import Observation
from oracle_service.distill import DistillationLog, LogRecord, Skipped, TokenUsage
from oracle_service.domain.features import Batch, features
from tests.conftest import highway_obs
from tests.distill_lines import BAD_LINES, log_line


def record(body: dict | None = None, action: int = 4, **fields) -> LogRecord:
    observation = Observation.model_validate(body if body is not None else highway_obs())
    usage = TokenUsage(input_tokens=10, output_tokens=2, cache_write_tokens=0, cache_read_tokens=0)
    return LogRecord(
        **{
            "prompt_id": "sha256:x", "model": "claude:test", "variant": observation.prompt,
            "observation": observation, "action": action,
            "label": ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")[action],
            "rationale": "close leader", "usage": usage, "cost_usd": 0.001, **fields,
        }
    )  # fmt: skip


def test_lines_are_whole_and_a_torn_last_line_waits(tmp_path: Path) -> None:
    log = DistillationLog(tmp_path)
    for action in (1, 3, 4):
        log.append(record(action=action))
    with log.path.open("ab") as f:
        f.write(b'{"torn": ')  # a crash mid-line
    skipped = Skipped()
    read = list(log.records(0, skipped))
    assert [r.action for _, r in read] == [1, 3, 4] and all(r.ts > 0 for _, r in read)
    assert skipped.count == 0  # torn: not a bad line, only not complete yet
    assert read[-1][0] == log.path.stat().st_size - len(b'{"torn": ')
    assert json.loads(log.path.read_text().splitlines()[0])["label"] == "IDLE"
    assert os.path.basename(log.path) == "llm-answers.jsonl"


def test_what_the_writer_writes_reads_back_as_the_service_reads_the_request(tmp_path) -> None:
    """A request without the optional ``lanes_count`` is written as the service read it
    (``null``) and read back as the same record: its lanes are the env's default, by the
    service's own code, and its features are the service's."""
    body = highway_obs(others=[[1.0, 20.0, 4.0, -3.0, 0.0]])
    assert "lanes_count" not in body
    log = DistillationLog(tmp_path)
    written = record(body)
    log.append(written)
    assert '"lanes_count":null' in log.path.read_text()
    (read,) = list(log)
    assert read == written and read.observation.lanes_count is None
    # The line is the format the readers' tests write (tests.distill_lines).
    line = json.loads(log.path.read_text())
    assert line == {**log_line(body, 4, ts=line["ts"]), **{
        k: line[k] for k in ("rationale", "usage", "cost_usd")}}  # fmt: skip
    assert list(line) == list(log_line(body, 4))  # in the same order
    assert read.observation.road_lanes == 4
    served = features(Batch.of([Observation.model_validate(body)]), "scene")
    assert (features(Batch.of([read.observation]), "scene") == served).all()


def test_the_schema_refuses_a_record_that_disagrees_with_itself() -> None:
    with pytest.raises(ValueError, match="label 'IDLE' is not the name of action 4"):
        record(action=4, label="IDLE")
    with pytest.raises(ValueError, match="variant 'minimal' is not the observation's prompt"):
        record(variant="minimal")


@pytest.mark.parametrize("kind", sorted(BAD_LINES))
def test_a_bad_line_is_skipped_and_counted_and_the_next_is_read(kind: str, tmp_path) -> None:
    log = DistillationLog(tmp_path)
    log.append(record(action=1))
    with log.path.open("ab") as f:
        f.write(BAD_LINES[kind] + b"\n")
        bad_end = f.tell()
    log.append(record(action=3))
    skipped = Skipped()
    read = list(log.records(0, skipped))
    assert [r.action for _, r in read] == [1, 3]
    assert skipped.count == 1 and skipped.last_end == bad_end
    assert skipped.first is not None and skipped.first.startswith(
        f"the line ending at byte {bad_end}: "
    )
    assert len(skipped.first) < 300  # the reason, never the line itself
    assert list(log.records(bad_end)) == read[1:]  # a later read starts past it


def test_the_first_bad_line_is_named_and_the_rest_counted(tmp_path) -> None:
    log = DistillationLog(tmp_path)
    with log.path.open("ab") as f:
        for kind in ("invalid UTF-8", "a field missing", "not an object"):
            f.write(BAD_LINES[kind] + b"\n")
    skipped = Skipped()
    assert list(log.records(0, skipped)) == []
    assert skipped.count == 3
    assert "invalid unicode code point" in str(skipped.first)
    assert str(skipped).startswith("3 bad lines skipped (the line ending at byte 11: ")
