"""The SB3 callbacks of a training run: checkpoints, and the progress that ``launch`` reads."""

from __future__ import annotations

import json
import pickle
import time
from collections import deque
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from common.files import replacing, write_atomically
from trainer.checkpoints import buffer_path, model_path, random_streams, rng_path, stats_path
from trainer.wrappers import shaped_stats


class Checkpoints(BaseCallback):
    """Every ``every`` calls, a checkpoint in ``OUT/checkpoints``: the replay buffer
    (``dqn_replay_buffer_<steps>_steps.pkl``; only the newest is kept, 6 MB each), the
    shaping's counts so far (``oracle_stats_<steps>_steps.json``: a resumed run continues
    them), the random streams of the envs and the agent (``rng_<steps>_steps.pkl``: a resumed
    run continues them, :func:`trainer.checkpoints.random_streams`) and last the model
    (``dqn_<steps>_steps.zip``, SB3's names). Each file is written beside its name and
    renamed into place, the model last, so a process killed mid-write leaves the previous
    checkpoint whole and never a model without its buffer."""

    def __init__(self, out: Path, every: int) -> None:
        super().__init__()
        self.out = Path(out)
        self.every = every

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            self.save()
        return True

    def save(self) -> None:
        folder = self.out / "checkpoints"
        folder.mkdir(parents=True, exist_ok=True)
        steps = self.num_timesteps
        buffer = buffer_path(self.out, steps)
        model: Any = self.model  # an off-policy algorithm (DQN): it has a replay buffer
        with replacing(buffer) as tmp:
            model.save_replay_buffer(tmp)
        stats = shaped_stats(self.training_env)
        if stats:
            write_atomically(stats_path(self.out, steps), json.dumps(stats))
        write_atomically(rng_path(self.out, steps), pickle.dumps(random_streams(model)))
        with replacing(model_path(self.out, steps)) as tmp:
            model.save(tmp)
        for old in folder.glob("dqn_replay_buffer_*_steps.pkl"):
            if old != buffer:
                old.unlink(missing_ok=True)
        for old in folder.glob("rng_*_steps.pkl"):
            if old != rng_path(self.out, steps):
                old.unlink(missing_ok=True)


class Progress(BaseCallback):
    """Writes ``OUT/progress.json`` and the oracle's figures to TensorBoard every ``every``
    seconds, and once more at the end (``"done": true``)."""

    def __init__(self, out: Path, total: int, every: float) -> None:
        super().__init__()
        self.out = Path(out)
        self.total = total  # [steps] the run's target, reported beside the steps done
        self.every = every  # [s]
        self.returns: deque[float] = deque(maxlen=20)
        self.episodes = 0
        self._last = 0.0
        self._start = time.perf_counter()
        self._start_steps = 0

    def _on_training_start(self) -> None:
        self._start_steps = self.model.num_timesteps

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            episode = info.get("episode")
            if episode is not None:
                self.episodes += 1
                self.returns.append(float(episode["r"]))
        now = time.perf_counter()
        if now - self._last >= self.every:
            self._last = now
            self.write(now)
        return True

    def _on_training_end(self) -> None:
        self.write(time.perf_counter(), done=True)

    def write(self, now: float, done: bool = False) -> None:
        stats = shaped_stats(self.training_env)
        for key, value in stats.items():
            if isinstance(value, int | float):  # not the per-source dict
                self.logger.record(f"oracle/{key.removeprefix('oracle_')}", value)
        steps = self.model.num_timesteps
        rate = (steps - self._start_steps) / max(now - self._start, 1e-9)
        progress = {
            "timesteps": steps,
            "total": self.total,
            "steps_per_s": round(rate, 1),
            "episodes": self.episodes,
            "recent_return": (sum(self.returns) / len(self.returns)) if self.returns else None,
            "done": done,
            **stats,
        }
        write_atomically(self.out / "progress.json", json.dumps(progress))  # launch reads it
