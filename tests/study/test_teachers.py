"""The study's fake teacher servers (``trainer.study.teachers.fake_servers``), started by the
project's one launcher: one ``python -m fakes.teacher`` per latency, each answering on its port,
stopped on exit; a server that cannot start is a StudyError naming its log."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.processes import listening
from trainer.study.errors import StudyError
from trainer.study.teachers import fake_servers

pytestmark = pytest.mark.slow  # fake teacher processes


def test_one_server_per_latency_listens_until_the_block_ends(tmp_path: Path) -> None:
    with fake_servers("careful", [0.0, 0.0], tmp_path) as urls:
        (url,) = urls.values()  # one latency, one server
        port = int(url.rsplit(":", 1)[1])
        assert listening(port)
    assert not listening(port)
    assert "listening on" in (tmp_path / "fake-teacher-0s.log").read_text()


def test_a_server_that_cannot_start_names_its_exit_and_log(tmp_path: Path) -> None:
    log_path = tmp_path / "fake-teacher--1s.log"
    with pytest.raises(StudyError) as raised, fake_servers("careful", [-1.0], tmp_path):
        pass
    message = str(raised.value)
    assert message.startswith("the fake teacher exited with 2 before it answered")
    assert str(log_path) in message and "--latency must be >= 0" in message
