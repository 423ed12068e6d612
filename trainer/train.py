"""``python -m trainer.train``: a DQN on highway or roundabout, reward optionally oracle-shaped.

    python -m trainer.train --env highway --shaping oracle --timesteps 100000 --seed 0 \\
        --oracle-url http://127.0.0.1:8000 --out runs/shaped-s0

Defaults are the thesis's (learning rate 5e-4, exploration fraction 0.7, 100 000 steps) on
highway-env's SB3 recipe (MLP 256x256, buffer 15 000, learning starts 200, batch 32, gamma 0.8,
target update every 50 steps). A run directory holds::

    config.json        the run's whole configuration (written first)
    model.zip          the final DQN (also written on Ctrl-C)
    checkpoints/       dqn_<steps>_steps.zip every --checkpoint-every steps, and the newest
                       checkpoint's replay buffer (older buffers are deleted: 6 MB each)
    monitor/           SB3 Monitor CSVs, one per env: the *environment* return of each episode
    tb/                TensorBoard logs (rollout/, train/, oracle/agreement, oracle/missed)
    progress.json      steps done, steps/s, episodes, recent return, oracle misses (for launch)

``--resume`` continues from the newest checkpoint of ``--out`` (model and replay buffer).
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import logging
import os
import re
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from oracle_service.schemas import ENV_NAMES, PROMPT_VARIANTS, PromptVariant
from trainer.envs import EnvConfig, make_env
from trainer.errors import OracleUnavailable, TrainerError

log = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    shaping: str = "none"  # "none" | "oracle"
    timesteps: int = 100_000  # env steps in total (over all --n-envs)
    seed: int = 0
    n_envs: int = 1
    # Envs in subprocesses, gradient steps while they step (trainer.overlap). None: where it
    # measured faster, i.e. with shaping or more than one env; one unshaped env is faster in
    # this process (the pipe costs more than the overlap saves).
    overlap: bool | None = None
    out: Path = Path("runs/default")
    # The oracle
    oracle_url: str = "http://127.0.0.1:8000"
    oracle_api_key: str | None = None
    oracle_timeout: float = 5.0  # [s] to wait for a prefetched answer before a step goes unshaped
    oracle_required: bool = False  # fail instead of training on env reward alone
    oracle_wait: float = 15.0  # [s] to wait for the oracle's /ready at the start
    prompt: PromptVariant = "full"  # one of oracle_service.schemas.PROMPT_VARIANTS
    env_weight: float = 0.7
    llm_weight: float = 0.3
    # DQN
    learning_rate: float = 5e-4
    exploration_fraction: float = 0.7
    exploration_final_eps: float = 0.05
    net_arch: tuple[int, ...] = (256, 256)
    buffer_size: int = 15_000
    learning_starts: int = 200
    batch_size: int = 32
    gamma: float = 0.8
    target_update_interval: int = 50
    train_freq: int = 1
    gradient_steps: int = 1
    checkpoint_every: int = 10_000  # [steps]
    progress_bar: bool = True
    progress_every: float = 2.0  # [s] between writes of progress.json

    def __post_init__(self) -> None:
        if self.shaping not in ("none", "oracle"):
            raise ValueError(f"shaping must be 'none' or 'oracle', got {self.shaping!r}")
        for name in ("timesteps", "n_envs", "buffer_size", "batch_size", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.learning_starts < 0:
            raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts}")
        if not self.progress_every > 0:
            raise ValueError(f"progress_every must be > 0 seconds, got {self.progress_every}")

    @property
    def uses_overlap(self) -> bool:
        if self.overlap is not None:
            return self.overlap
        return self.shaping == "oracle" or self.n_envs > 1

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["out"] = str(self.out)
        data["oracle_api_key"] = "***" if self.oracle_api_key else None
        return data


def _range(text: str) -> float | tuple[float, float]:
    if ":" in text:
        low, high = text.split(":", 1)
        return (float(low), float(high))
    return float(text)


def _seed(text: str) -> int:
    if text == "random":
        import secrets

        return secrets.randbelow(2**31)
    return int(text)


def _lane(text: str) -> int | tuple[int, int] | None:
    if text == "random":
        return None
    if ":" in text:
        low, high = text.split(":", 1)
        return (int(low), int(high))
    return int(text)


def parse_args(argv: list[str] | None = None) -> tuple[TrainConfig, bool]:
    p = argparse.ArgumentParser(
        prog="python -m trainer.train", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--env", choices=ENV_NAMES, default="highway")
    p.add_argument(
        "--slow", action="store_true", help="highway-v0 (15 Hz) instead of highway-fast-v0"
    )
    p.add_argument("--shaping", choices=["none", "oracle"], default="none")
    p.add_argument("--timesteps", type=int, default=100_000)
    p.add_argument("--seed", type=_seed, default=0, help="an integer, or 'random' (recorded)")
    p.add_argument("--n-envs", type=int, default=1)
    p.add_argument(
        "--overlap",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="step the envs in subprocesses and take DQN's gradient step while they step; "
        "--no-overlap: SB3's order, one env in this process (default: overlap with shaping "
        "or --n-envs > 1)",
    )
    p.add_argument("--oracle-url", default=os.environ.get("ORACLE_URL", "http://127.0.0.1:8000"))
    p.add_argument("--oracle-timeout", type=float, default=5.0, help="[s] per step")
    p.add_argument(
        "--oracle-required", action="store_true", help="fail fast when the oracle misses"
    )
    p.add_argument("--prompt", choices=PROMPT_VARIANTS, default="full")
    p.add_argument("--env-weight", type=float, default=0.7)
    p.add_argument("--llm-weight", type=float, default=0.3)
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run directory (default runs/<env>-<shaping>-s<seed>)",
    )
    p.add_argument(
        "--resume", action="store_true", help="continue from the newest checkpoint in --out"
    )
    p.add_argument("--density", type=_range, default=1.0, help="vehicles_density, N or LOW:HIGH")
    p.add_argument("--initial-spacing", type=_range, default=1.0, help="N or LOW:HIGH")
    p.add_argument("--ego-spacing", type=_range, default=2.0, help="N or LOW:HIGH")
    p.add_argument("--initial-lane", type=_lane, default=None, help="N, LOW:HIGH or random")
    p.add_argument("--lanes", type=int, default=4)
    p.add_argument("--duration", type=int, default=None, help="[s] per episode")
    p.add_argument("--net-arch", default="256,256", help="hidden layer sizes, comma separated")
    p.add_argument("--learning-rate", type=float, default=5e-4)
    p.add_argument("--exploration-fraction", type=float, default=0.7)
    p.add_argument("--buffer-size", type=int, default=15_000)
    p.add_argument("--learning-starts", type=int, default=200)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--gamma", type=float, default=0.8)
    p.add_argument("--target-update", type=int, default=50)
    p.add_argument("--checkpoint-every", type=int, default=10_000)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--progress-every", type=float, default=2.0, metavar="SECONDS",
        help="how often progress.json is rewritten (default 2)",
    )  # fmt: skip
    a = p.parse_args(argv)
    env = EnvConfig(
        env=a.env,
        fast=not a.slow,
        **(
            {}
            if a.env == "roundabout"
            else {
                "vehicles_density": a.density,
                "initial_spacing": a.initial_spacing,
                "ego_spacing": a.ego_spacing,
                "initial_lane": a.initial_lane,
                "lanes_count": a.lanes,
            }
        ),
        duration=a.duration,
    )
    out = a.out or Path("runs") / f"{a.env}-{a.shaping}-s{a.seed}"
    config = TrainConfig(
        env=env,
        shaping=a.shaping,
        timesteps=a.timesteps,
        seed=a.seed,
        n_envs=a.n_envs,
        overlap=a.overlap,
        out=out,
        oracle_url=a.oracle_url,
        oracle_api_key=os.environ.get("ORACLE_API_KEY"),
        oracle_timeout=a.oracle_timeout,
        oracle_required=a.oracle_required,
        prompt=a.prompt,
        env_weight=a.env_weight,
        llm_weight=a.llm_weight,
        learning_rate=a.learning_rate,
        exploration_fraction=a.exploration_fraction,
        net_arch=tuple(int(x) for x in a.net_arch.split(",") if x),
        buffer_size=a.buffer_size,
        learning_starts=a.learning_starts,
        batch_size=a.batch_size,
        gamma=a.gamma,
        target_update_interval=a.target_update,
        checkpoint_every=a.checkpoint_every,
        progress_bar=not a.no_progress,
        progress_every=a.progress_every,
    )
    return config, a.resume


def _env_factory(config: TrainConfig, rank: int) -> Any:
    def build() -> Any:
        from stable_baselines3.common.monitor import Monitor

        from trainer.wrappers import OracleRequestInfo

        env = make_env(config.env)
        # The Monitor sits under the shaping: it records the environment's own return.
        env = Monitor(env, filename=str(config.out / "monitor" / str(rank)))
        if config.shaping == "oracle":
            env = OracleRequestInfo(env, prompt=config.prompt)
        return env

    return build


def build_vec_env(config: TrainConfig, client: Any = None) -> Any:
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    factories = [_env_factory(config, rank) for rank in range(config.n_envs)]
    # With overlap even one env steps in a subprocess, so that the gradient step, the agent's
    # forward pass and the oracle's round trip all run while it steps (trainer.overlap).
    overlap = config.uses_overlap
    in_process = config.n_envs == 1 and not overlap
    venv: Any = DummyVecEnv(factories) if in_process else SubprocVecEnv(factories)
    venv.seed(config.seed)
    if config.shaping == "oracle":
        from trainer.wrappers import OracleShapedVecEnv

        venv = OracleShapedVecEnv(
            venv,
            client,
            env_weight=config.env_weight,
            llm_weight=config.llm_weight,
            timeout=config.oracle_timeout,
            required=config.oracle_required,
        )
    if overlap:
        from trainer.overlap import TrainDuringStep

        venv = TrainDuringStep(venv)
    return venv


def latest_checkpoint(out: Path) -> tuple[Path, Path | None] | None:
    found = []
    for path in (out / "checkpoints").glob("dqn_*_steps.zip"):
        m = re.fullmatch(r"dqn_(\d+)_steps\.zip", path.name)
        if m:
            found.append((int(m.group(1)), path))
    if not found:
        return None
    steps, model = max(found)
    buffer = out / "checkpoints" / f"dqn_replay_buffer_{steps}_steps.pkl"
    return model, buffer if buffer.exists() else None


def _checkpoint_callback(config: TrainConfig) -> Any:
    from stable_baselines3.common.callbacks import CheckpointCallback

    class Checkpoints(CheckpointCallback):
        """SB3's checkpoints, keeping only the newest replay buffer."""

        def _on_step(self) -> bool:
            keep = super()._on_step()
            if self.n_calls % self.save_freq == 0:
                newest = latest_checkpoint(config.out)
                for old in (config.out / "checkpoints").glob("dqn_replay_buffer_*_steps.pkl"):
                    if newest is None or old != newest[1]:
                        old.unlink(missing_ok=True)
            return keep

    return Checkpoints(
        save_freq=max(config.checkpoint_every // config.n_envs, 1),
        save_path=str(config.out / "checkpoints"),
        name_prefix="dqn",
        save_replay_buffer=True,
    )


def _progress_callback(config: TrainConfig) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    from trainer.wrappers import shaped_stats

    class Progress(BaseCallback):
        """Writes progress.json and the oracle's figures to TensorBoard every few seconds."""

        def __init__(self) -> None:
            super().__init__()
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
            if now - self._last >= config.progress_every:
                self._last = now
                self.write(now)
            return True

        def _on_training_end(self) -> None:
            self.write(time.perf_counter(), done=True)

        def write(self, now: float, done: bool = False) -> None:
            stats = shaped_stats(self.training_env)
            for key, value in stats.items():
                self.logger.record(f"oracle/{key.removeprefix('oracle_')}", value)
            steps = self.model.num_timesteps
            rate = (steps - self._start_steps) / max(now - self._start, 1e-9)
            progress = {
                "timesteps": steps,
                "total": config.timesteps,
                "steps_per_s": round(rate, 1),
                "episodes": self.episodes,
                "recent_return": (sum(self.returns) / len(self.returns)) if self.returns else None,
                "done": done,
                **stats,
            }
            tmp = config.out / "progress.json.tmp"
            tmp.write_text(json.dumps(progress))
            tmp.replace(config.out / "progress.json")  # atomic: launch reads it any time

    return Progress()


def train(config: TrainConfig, resume: bool = False, client: Any = None) -> Path:
    """Train (or resume) one run; returns the path of the saved model."""
    import torch
    from stable_baselines3.common.callbacks import CallbackList

    from trainer.client import OracleClient
    from trainer.overlap import OverlappedDQN as DQN

    torch.set_num_threads(1)  # one core per worker; n_envs and launch use the others
    out = config.out
    (out / "monitor").mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(config.to_dict(), indent=2, default=str))

    own_client = False
    if config.shaping == "oracle" and client is None:
        client = OracleClient(config.oracle_url, api_key=config.oracle_api_key, timeout=10.0)
        own_client = True
        try:
            client.wait_ready(timeout=config.oracle_wait)
        except OracleUnavailable as exc:
            if config.oracle_required:
                raise OracleUnavailable(
                    f"oracle at {config.oracle_url} is not ready and --oracle-required is set: "
                    f"{exc}"
                ) from exc
            log.warning("oracle at %s not ready (%s); steps go unshaped until it answers",
                        config.oracle_url, exc)  # fmt: skip

    venv = build_vec_env(config, client)
    checkpoint = latest_checkpoint(out) if resume else None
    if resume and checkpoint is None:
        log.warning("no checkpoint in %s; starting from scratch", out / "checkpoints")
    if checkpoint is not None:
        model_path, buffer_path = checkpoint
        model = DQN.load(model_path, env=venv, device="cpu", tensorboard_log=str(out / "tb"))
        if buffer_path is not None:
            model.load_replay_buffer(buffer_path)
        log.info("resuming %s at %d steps", out, model.num_timesteps)
    else:
        model = DQN(
            "MlpPolicy",
            venv,
            learning_rate=config.learning_rate,
            buffer_size=config.buffer_size,
            learning_starts=config.learning_starts,
            batch_size=config.batch_size,
            gamma=config.gamma,
            train_freq=config.train_freq,
            gradient_steps=config.gradient_steps,
            target_update_interval=config.target_update_interval,
            exploration_fraction=config.exploration_fraction,
            exploration_final_eps=config.exploration_final_eps,
            policy_kwargs={"net_arch": list(config.net_arch)},
            tensorboard_log=str(out / "tb"),
            seed=config.seed,
            device="cpu",
            verbose=0,
        )
    remaining = config.timesteps - model.num_timesteps
    callbacks = CallbackList([_checkpoint_callback(config), _progress_callback(config)])
    final = out / "model.zip"
    # Everything built so far (env, networks, buffer, client) lives for the whole run: keep it
    # out of the garbage collector's full passes, which otherwise walk it again and again.
    gc.collect()
    gc.freeze()
    try:
        if remaining > 0:
            model.learn(
                total_timesteps=remaining,
                callback=callbacks,
                reset_num_timesteps=checkpoint is None,
                progress_bar=config.progress_bar,
                tb_log_name="dqn",
            )
    except KeyboardInterrupt:
        log.warning("interrupted at %d steps; saving %s", model.num_timesteps, final)
        model.save(final)
        raise
    finally:
        venv.close()
        if own_client:
            client.close()
    model.save(final)
    return final


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request otherwise
    # `docker stop` and `launch` may send SIGTERM: stop like Ctrl-C, saving the model.
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        config, resume = parse_args(argv)
    except ValueError as exc:
        print(f"invalid configuration: {exc}", file=sys.stderr)
        return 2
    try:
        path = train(config, resume=resume)
    except KeyboardInterrupt:
        return 130
    except TrainerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"model saved to {path}; logs under {config.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
