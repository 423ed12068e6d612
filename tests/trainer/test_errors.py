"""The trainer's exception tree: one root, names apart from the service's, no SystemExit."""

from __future__ import annotations

import inspect
import re

import pytest

import oracle_service.errors as service_errors
import trainer.errors as trainer_errors
from tests.conftest import ROOT, free_port
from trainer.errors import (
    DemoStepFailed,
    OracleMissed,
    OracleRejected,
    OracleRequestFailed,
    OracleUnavailable,
    RunError,
    TrainerError,
)
from trainer.train import TrainConfig, main, train


def _classes(module) -> dict[str, type]:
    return {
        name: obj
        for name, obj in vars(module).items()
        if inspect.isclass(obj)
        and issubclass(obj, BaseException)
        and obj.__module__ == module.__name__
    }


def test_every_trainer_error_has_the_one_root_and_is_drawn_in_the_docstring():
    classes = _classes(trainer_errors)
    assert set(classes) == {
        "TrainerError",
        "OracleRequestFailed",
        "OracleUnavailable",
        "OracleRejected",
        "OracleMissed",
        "RunError",
        "DemoStepFailed",
    }
    for name, cls in classes.items():
        assert issubclass(cls, TrainerError), name
        assert re.search(rf"\b{name}\b", trainer_errors.__doc__ or ""), f"{name} not in the tree"
    assert issubclass(OracleUnavailable, OracleRequestFailed)
    assert issubclass(OracleRejected, OracleRequestFailed)
    assert issubclass(RunError, ValueError)  # callers catching ValueError still catch it
    assert not issubclass(OracleMissed, OracleRequestFailed)
    assert not issubclass(DemoStepFailed, OracleRequestFailed)


def test_no_class_name_is_shared_with_the_service():
    assert not set(_classes(trainer_errors)) & set(_classes(service_errors))


def test_no_systemexit_outside_a_main():
    offenders = []
    for package in ("trainer", "macbf"):
        for path in sorted((ROOT / package).rglob("*.py")):
            function = None
            for number, line in enumerate(path.read_text().splitlines(), 1):
                if m := re.match(r"(def|async def) (\w+)", line):
                    function = m.group(2)
                if "SystemExit(" in line and function != "main" and "__main__" not in line:
                    offenders.append(f"{path.relative_to(ROOT)}:{number} in {function}")
    assert offenders == []


def test_a_required_oracle_that_is_not_ready_raises(tmp_path):
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    config = TrainConfig(
        shaping="oracle",
        oracle_url=url,
        oracle_required=True,
        oracle_wait=0.2,
        timesteps=10,
        out=tmp_path / "run",
        progress_bar=False,
    )
    with pytest.raises(OracleUnavailable, match=r"not ready and --oracle-required is set"):
        train(config)


def test_main_reports_a_trainer_error_in_one_line_and_exits_1(tmp_path, capsys):
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    argv = ["--shaping", "oracle", "--oracle-url", url, "--oracle-required", "--timesteps", "10"]
    argv += ["--out", str(tmp_path / "cli"), "--no-progress", "--oracle-wait", "0.2"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"error: oracle at {url} is not ready and --oracle-required is set" in err
    assert "Traceback" not in err
