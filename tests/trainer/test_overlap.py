"""Gradient steps overlapped with the env subprocesses: same count of updates as SB3's loop."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import DQN
from stable_baselines3.common.vec_env import DummyVecEnv

from trainer.envs import EnvConfig
from trainer.overlap import TrainDuringStep, find
from trainer.train import TrainConfig, build_vec_env, train


def test_deferred_work_runs_after_the_actions_went_out_and_before_the_results() -> None:
    import gymnasium as gym

    order: list[str] = []

    class Recorder(gym.Wrapper):
        def step(self, action):
            order.append("env")
            return self.env.step(action)

    venv = TrainDuringStep(DummyVecEnv([lambda: Recorder(gym.make("CartPole-v1"))]))
    venv.reset()
    venv.defer(lambda: order.append("train"))
    venv.step_async(np.array([0]))
    order.append("sent")
    venv.step_wait()
    # DummyVecEnv steps in step_wait; a SubprocVecEnv's envs are already stepping at "train".
    assert order == ["train", "sent", "env"] and venv.overlapped == 1
    venv.defer(lambda: order.append("first"))
    venv.defer(lambda: order.append("second"))  # the older one runs first, never dropped
    venv.flush()
    assert order[-2:] == ["first", "second"]
    assert find(venv) is venv and find(venv.venv) is None
    venv.close()


def _config(tmp_path, overlap: bool) -> TrainConfig:
    return TrainConfig(
        env=EnvConfig(duration=15),
        timesteps=160,
        n_envs=2,
        overlap=overlap,
        learning_starts=40,
        net_arch=(16,),
        buffer_size=500,
        out=tmp_path / ("on" if overlap else "off"),
        progress_bar=False,
        checkpoint_every=100,
    )


@pytest.mark.slow  # SB3's subprocess envs
def test_overlap_takes_as_many_gradient_steps_as_sb3(tmp_path, monkeypatch) -> None:
    import trainer.train

    built: list[bool] = []  # whether the vector env each training ran on overlaps

    def build_and_record(*args, **kwargs):
        venv = build_vec_env(*args, **kwargs)
        built.append(find(venv) is not None)
        return venv

    # The training's own vector env is checked (not one built beside it: two more processes).
    monkeypatch.setattr(trainer.train, "build_vec_env", build_and_record)
    counts = {}
    for overlap in (True, False):
        config = _config(tmp_path, overlap)
        model = DQN.load(train(config), device="cpu")
        counts[overlap] = model._n_updates
    assert built == [True, False]
    # (160 - 40) / 2 vector steps after learning starts, one gradient step each.
    assert counts[True] == counts[False] >= 50
    assert (tmp_path / "on" / "checkpoints").is_dir()


def test_overlap_by_default_where_it_measured_faster() -> None:
    from trainer.train import parse_args

    assert TrainConfig().uses_overlap is False  # one unshaped env: in this process
    assert TrainConfig(shaping="oracle").uses_overlap is True
    assert TrainConfig(n_envs=2).uses_overlap is True
    assert TrainConfig(shaping="oracle", overlap=False).uses_overlap is False
    assert parse_args(["--shaping", "oracle", "--no-overlap"])[0].uses_overlap is False
    assert parse_args(["--overlap"])[0].uses_overlap is True
