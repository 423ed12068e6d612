"""``python -m trainer.train``: a DQN on highway or roundabout, reward optionally oracle-shaped.

    python -m trainer.train --env highway --shaping oracle --timesteps 100000 --seed 0 \\
        --oracle-url http://127.0.0.1:8000 --out runs/shaped-s0

Defaults are the thesis's (learning rate 5e-4, exploration fraction 0.7, 100 000 steps) on
highway-env's SB3 recipe (MLP 256x256, buffer 15 000, learning starts 200, batch 32, gamma 0.8,
target update every 50 steps). A run directory holds::

    config.json        the run's whole configuration (written first)
    model.zip          the final DQN (also written on Ctrl-C)
    checkpoints/       dqn_<steps>_steps.zip every --checkpoint-every steps, the newest
                       checkpoint's replay buffer (older buffers are deleted: 6 MB each) and
                       the shaping's counts; each file renamed into place once written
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
import signal
import sys
from pathlib import Path
from typing import Any

from common.cli import add_arguments, from_args
from trainer.checkpoints import checkpoint_steps, rewind_monitors, usable_checkpoint
from trainer.config import TrainConfig
from trainer.envs import make_env
from trainer.errors import OracleUnavailable, TrainerError
from trainer.teaching.model import new_model, resumed_model, teach

log = logging.getLogger(__name__)


def parse_args(argv: list[str] | None = None) -> tuple[TrainConfig, bool]:
    """The config and ``--resume`` of a ``python -m trainer.train`` command line."""
    parser = argparse.ArgumentParser(
        prog="python -m trainer.train", description=(__doc__ or "").split("\n\n")[0]
    )
    add_arguments(parser, TrainConfig)
    parser.add_argument(
        "--resume", action="store_true", help="continue from the newest checkpoint in --out"
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="JSON",
        help="take the whole configuration from this file (a run's config.json); the other "
        "options are then not read",
    )
    namespace = parser.parse_args(argv)
    if namespace.config is not None:
        try:
            data = json.loads(namespace.config.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ValueError(f"--config {namespace.config}: {exc}") from exc
        if not isinstance(data, dict):
            raise ValueError(f"--config {namespace.config}: not a JSON object")
        config = TrainConfig.from_dict(data)
        if config.oracle_api_key is None and os.environ.get("ORACLE_API_KEY"):
            config.oracle_api_key = os.environ["ORACLE_API_KEY"]
        return config, namespace.resume
    return from_args(TrainConfig, namespace), namespace.resume


def _env_factory(config: TrainConfig, rank: int, append: bool = False) -> Any:
    def build() -> Any:
        from stable_baselines3.common.monitor import Monitor

        from trainer.wrappers import OracleRequestInfo

        env = make_env(config.env)
        # The Monitor sits under the shaping: it records the environment's own return.
        # A resumed run appends to the episodes logged up to its checkpoint.
        filename = str(config.run_dir / "monitor" / str(rank))
        env = Monitor(env, filename=filename, override_existing=not append)
        if config.shaped:
            env = OracleRequestInfo(env, prompt=config.prompt)
        return env

    return build


def build_vec_env(config: TrainConfig, client: Any = None, append_monitor: bool = False) -> Any:
    """The run's vector env: its sub-envs, the shaping wrapper of its teaching method (when it
    has one: :mod:`trainer.teaching`), the overlap of the gradient step. The envs are seeded
    with the run's seed; a resumed run continues their streams instead
    (:func:`trainer.checkpoints.continue_streams`)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    factories = [_env_factory(config, rank, append_monitor) for rank in range(config.n_envs)]
    # With overlap even one env steps in a subprocess, so that the gradient step, the agent's
    # forward pass and the oracle's round trip all run while it steps (trainer.overlap).
    overlap = config.uses_overlap
    in_process = config.n_envs == 1 and not overlap
    venv: Any = DummyVecEnv(factories) if in_process else SubprocVecEnv(factories)
    venv.seed(config.seed)
    if config.shaped:
        from trainer.teaching.guide import Guide
        from trainer.teaching.rewards import PlaceboTeacher, reward_term
        from trainer.wrappers import OracleShapedVecEnv

        placebo = PlaceboTeacher(config.seed) if config.shaping == "placebo" else None
        guide = None
        if config.jump_start or config.shield:
            guide = Guide(
                config.n_envs,
                jump_start=config.jump_start,
                total_steps=config.timesteps,
                fraction=config.teach_fraction,
                shield=config.shield,
            )
        venv = OracleShapedVecEnv(
            venv,
            placebo or client,
            env_weight=config.env_weight,
            llm_weight=config.llm_weight,
            timeout=config.oracle_timeout,
            required=config.oracle_required,
            term=reward_term(
                config.shaping, config.env_weight, config.llm_weight, config.gamma, config.n_envs
            ),
            guide=guide,
            parts=(placebo,) if placebo is not None else (),
        )
    if overlap:
        from trainer.overlap import TrainDuringStep

        venv = TrainDuringStep(venv)
    return venv


def _describe_teacher(config: TrainConfig, client: Any) -> str | None:
    """Who teaches, for config.json: the study's words, else the oracle's chain."""
    if config.teacher is not None:
        return config.teacher
    if config.shaping == "placebo" and not config.asks_oracle:
        return "placebo: uniformly random actions, no oracle asked"
    if not config.asks_oracle:
        return None
    try:
        chain = ",".join(client.backend().get("chain", []))
    except Exception as exc:
        log.warning("could not ask the oracle for its chain: %s", exc)
        return f"the oracle at {config.oracle_url}"
    return f"the oracle's chain {chain} at {config.oracle_url}"


def _connect(config: TrainConfig) -> Any:
    """A client of the run's oracle, waited for (``--oracle-required``: or an error)."""
    from trainer.client import OracleClient

    client = OracleClient(config.oracle_url, api_key=config.oracle_api_key, timeout=10.0)
    try:
        client.wait_ready(timeout=config.oracle_wait)
    except OracleUnavailable as exc:
        if config.oracle_required or config.demonstrations:
            client.close()
            why = "--oracle-required is set" if config.oracle_required else (
                "--demonstrations are driven by it"
            )  # fmt: skip
            raise OracleUnavailable(
                f"oracle at {config.oracle_url} is not ready and {why}: {exc}"
            ) from exc
        log.warning("oracle at %s not ready (%s); steps go unshaped until it answers",
                    config.oracle_url, exc)  # fmt: skip
    return client


def train(config: TrainConfig, resume: bool = False, client: Any = None) -> Path:
    """Train (or resume) one run; returns the path of the saved model."""
    import torch
    from stable_baselines3.common.callbacks import CallbackList

    from trainer.callbacks import Checkpoints, Progress

    torch.set_num_threads(1)  # one core per worker; n_envs and launch use the others
    out = config.run_dir
    (out / "monitor").mkdir(parents=True, exist_ok=True)
    own_client = False
    if config.asks_oracle and client is None:
        client = _connect(config)
        own_client = True
    config = dataclasses.replace(config, teacher=_describe_teacher(config, client))
    (out / "config.json").write_text(json.dumps(config.to_dict(), indent=2, default=str))

    checkpoint = usable_checkpoint(out) if resume else None
    if resume and checkpoint is None:
        log.warning("no checkpoint in %s; starting from scratch", out / "checkpoints")
    if checkpoint is not None:
        rewind_monitors(out, checkpoint_steps(checkpoint[0]), config.n_envs)
    venv = build_vec_env(config, client, append_monitor=checkpoint is not None)
    try:
        if checkpoint is not None:
            model = resumed_model(config, venv, out, checkpoint)
        else:
            model = new_model(config, venv, out)
        teach(config, model, client, out, fresh=checkpoint is None)
    except BaseException:
        venv.close()
        if own_client:
            client.close()
        raise
    remaining = config.timesteps - model.num_timesteps
    callbacks = CallbackList(
        [
            Checkpoints(out, every=max(config.checkpoint_every // config.n_envs, 1)),
            Progress(out, total=config.timesteps, every=config.progress_every),
        ]
    )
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
    print(f"model saved to {path}; logs under {config.run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
