"""Building a run's taught DQN: a new one, one resumed from its checkpoint (its random streams
continued), and the teaching losses and demonstrations it is given (:mod:`trainer.teaching`)."""

from __future__ import annotations

import json
import logging
import pickle
from pathlib import Path
from typing import Any

from trainer.checkpoints import checkpoint_steps, stats_path
from trainer.config import TrainConfig

log = logging.getLogger(__name__)


def new_model(config: TrainConfig, venv: Any, out: Path) -> Any:
    from trainer.teaching.buffer import TeacherReplayBuffer
    from trainer.teaching.dqn import TeachingDQN

    taught_buffer = config.demonstrations > 0 or config.distill_weight > 0
    return TeachingDQN(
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
        replay_buffer_class=TeacherReplayBuffer if taught_buffer else None,
        tensorboard_log=str(out / "tb"),
        seed=config.seed,
        device="cpu",
        verbose=0,
    )


def resumed_model(config: TrainConfig, venv: Any, out: Path, checkpoint: Any) -> Any:
    from trainer.checkpoints import continue_streams, rng_path
    from trainer.teaching.dqn import TeachingDQN

    model_path, buffer_path = checkpoint
    steps = checkpoint_steps(model_path)
    _restore_stats(venv, out, steps)
    model = TeachingDQN.load(model_path, env=venv, device="cpu", tensorboard_log=str(out / "tb"))
    if buffer_path is None:
        log.warning("checkpoint %s has no replay buffer; resuming with an empty one", model_path)
    else:
        try:
            model.load_replay_buffer(buffer_path)
        except (EOFError, OSError, ValueError, pickle.UnpicklingError) as exc:
            log.warning("replay buffer %s is unreadable (%s); resuming with an empty one",
                        buffer_path, exc)  # fmt: skip
    streams = rng_path(out, steps)
    if streams.is_file():
        continue_streams(model, pickle.loads(streams.read_bytes()))
    else:  # a checkpoint from before the streams were saved: its episodes start over
        log.warning("checkpoint %s has no random streams; the envs are re-seeded", model_path)
    log.info("resuming %s at %d steps", out, model.num_timesteps)
    return model


def teach(config: TrainConfig, model: Any, client: Any, out: Path, fresh: bool) -> None:
    """The teaching losses' settings, and the demonstrations: recorded (or read back), put in
    the replay buffer, pretrained on when the run starts."""
    from trainer.teaching.buffer import TeacherReplayBuffer
    from trainer.teaching.demonstrations import FILE, record
    from trainer.teaching.dqn import Losses
    from trainer.teaching.rewards import reward_term

    model.losses = Losses(
        demo_share=config.demo_share if config.demonstrations else 0.0,
        demo_margin=config.demo_margin,
        demo_weight=config.demo_weight,
        distill_weight=config.distill_weight,
        distill_temperature=config.distill_temperature,
        fraction=config.teach_fraction,
    )
    buffer = model.replay_buffer
    if not config.demonstrations or not isinstance(buffer, TeacherReplayBuffer):
        return
    if buffer.demonstrations:
        return  # a resumed run's buffer holds them
    term = reward_term(config.shaping, config.env_weight, config.llm_weight, config.gamma, 1)
    demos = record(
        config.env, client, config.demonstrations, config.seed, term, out / FILE, config.prompt
    )
    buffer.add_demonstrations(
        demos.observations, demos.actions, demos.rewards, demos.next_observations, demos.dones
    )
    if fresh:
        log.info("pretraining on %d demonstrations: %d gradient steps", len(demos),
                 config.demo_pretrain)  # fmt: skip
        model.pretrain(config.demo_pretrain, config.batch_size)


def _restore_stats(venv: Any, out: Path, steps: int) -> None:
    """Continue the shaping's counts (asked, matched, sources) saved with the checkpoint."""
    from trainer.wrappers import shaping_wrapper

    wrapper = shaping_wrapper(venv)
    path = stats_path(out, steps)
    if wrapper is None or not path.is_file():
        return
    try:
        wrapper.oracle.restore(json.loads(path.read_text()))
    except (OSError, ValueError, AttributeError) as exc:
        log.warning("could not restore the shaping's counts from %s: %s", path, exc)
