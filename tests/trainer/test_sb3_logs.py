"""No training and no test leaves an ``SB3-*`` folder in the temporary directory.

Stable-Baselines3's ``learn()`` builds its logger with ``configure_logger``: without a
``tensorboard_log`` (and without a logger set by ``set_logger``) that falls back to
``configure(None, ...)``, which makes ``<tempdir>/SB3-<date-time>`` even when it writes nothing
there, one per ``learn()``. The trainer logs to its run's ``tb/``; the tests' own models are
given a logger of no folder."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")


@pytest.fixture
def tmp_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The process's temporary directory (``tempfile.gettempdir()``, which SB3 asks) for this
    test: an empty folder of its own."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    assert tempfile.gettempdir() == str(folder)
    return folder


def sb3_folders(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.glob("SB3-*"))


def test_the_teaching_tests_model_makes_no_sb3_folder(tmp_dir: Path) -> None:
    from tests.trainer.test_teaching import _taught_model
    from trainer.teaching.dqn import Losses

    model = _taught_model(Losses())
    model.logger.record("train/loss", 1.0)
    model.logger.dump(0)
    assert sb3_folders(tmp_dir) == []


@pytest.mark.slow  # two tiny DQN trainings (60 and 20 steps), in this process
def test_a_training_and_the_evaluation_tests_runs_make_no_sb3_folder(
    tmp_dir: Path, tmp_path: Path
) -> None:
    from tests.trainer.test_evaluate import make_run
    from trainer.envs import EnvConfig
    from trainer.train import TrainConfig, train

    run = make_run(tmp_path / "runs", "rl-s0", "none", 0)  # SB3's DQN.learn, 60 steps
    assert (run / "model.zip").is_file()
    assert sb3_folders(tmp_dir) == []
    config = TrainConfig(
        env=EnvConfig(duration=5), timesteps=20, learning_starts=10, net_arch=(8,),
        buffer_size=100, out=tmp_path / "run", progress_bar=False,
    )  # fmt: skip
    train(config)
    assert sb3_folders(tmp_dir) == []
    assert [p.name for p in (tmp_path / "run" / "tb").iterdir()] == ["dqn_1"]  # its own logs
