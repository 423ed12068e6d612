"""Gradient steps while the environments step: DQN's learning overlapped with env subprocesses.

Stable-Baselines3's off-policy loop is sequential: step every env, wait, store the transitions,
then take the gradient step while the env processes sit idle. With ``--n-envs`` > 1 the envs
live in subprocesses (``SubprocVecEnv``), so the gradient step can run in the main process while
they compute the next step instead. :class:`OverlappedDQN` defers each ``train()`` call to the
next :meth:`TrainDuringStep.step_async`, right after the actions went out to the subprocesses.

What changes: a gradient step is taken one env step later than SB3 would take it, so the action
of step *t + 1* comes from the network before the update computed after step *t* (the update
itself is the same: same replay buffer, same batch size, same count). Checkpoints and the end of
``learn()`` flush the deferred step, so the number of gradient steps is SB3's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3 import DQN
from stable_baselines3.common.vec_env import VecEnvWrapper


class TrainDuringStep(VecEnvWrapper):
    """Runs the work handed to :meth:`defer` while the wrapped envs step."""

    def __init__(self, venv: Any) -> None:
        super().__init__(venv)
        self._deferred: Callable[[], None] | None = None
        self.overlapped = 0  # deferred calls run during a step

    def defer(self, work: Callable[[], None]) -> None:
        self.flush()  # at most one pending call: an older one runs first
        self._deferred = work

    def flush(self) -> None:
        work, self._deferred = self._deferred, None
        if work is not None:
            work()

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(actions)
        if self._deferred is not None:
            self.overlapped += 1
            self.flush()

    def step_wait(self) -> Any:
        return self.venv.step_wait()

    def reset(self) -> Any:
        return self.venv.reset()

    def close(self) -> None:
        self._deferred = None
        self.venv.close()


def find(env: Any) -> TrainDuringStep | None:
    """The :class:`TrainDuringStep` in ``env``'s wrapper stack, if any."""
    while env is not None:
        if isinstance(env, TrainDuringStep):
            return env
        env = getattr(env, "venv", None)
    return None


class OverlappedDQN(DQN):
    """SB3's DQN, but with a :class:`TrainDuringStep` env its gradient steps run while the envs
    step. Without one it is SB3's DQN."""

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        runner = find(self.env)
        if runner is None:
            self._gradient_steps(gradient_steps, batch_size)
            return
        runner.defer(lambda: self._gradient_steps(gradient_steps, batch_size))

    def _gradient_steps(self, gradient_steps: int, batch_size: int) -> None:
        """The gradient steps themselves (SB3's; :class:`trainer.teaching.dqn.TeachingDQN`
        adds its losses)."""
        DQN.train(self, gradient_steps, batch_size)

    def learn(self, *args: Any, **kwargs: Any) -> Any:
        try:
            return super().learn(*args, **kwargs)
        finally:
            runner = find(self.env)
            if runner is not None:
                runner.flush()

    def save(self, *args: Any, **kwargs: Any) -> None:
        runner = find(self.env)
        if runner is not None:
            runner.flush()  # a checkpoint holds every gradient step taken so far
        super().save(*args, **kwargs)
