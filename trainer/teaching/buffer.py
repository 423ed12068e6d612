"""The replay buffer of a taught run: SB3's, plus the teacher's action of every transition
and a store of demonstrations sampled at a share the algorithm sets.

* ``teacher_actions[pos, env]``: the oracle's action for the state of that transition
  (``info["oracle_action"]`` of the shaping wrapper; -1 where it gave none), read by the
  distillation loss.
* Demonstrations (DQfD, Hester et al., AAAI 2018) live apart from the agent's transitions, so
  they are never overwritten: :meth:`add_demonstrations` stores them, and :meth:`sample` draws
  ``round(demo_share * batch_size)`` of every batch from them (``demo_share`` is set by
  :class:`trainer.teaching.dqn.TeachingDQN` as it decays). A demonstration's teacher action is
  the action taken in it.

The whole object is what ``save_replay_buffer`` pickles, so a checkpoint keeps both.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer


class TeacherSamples(NamedTuple):
    """A batch: SB3's ``ReplayBufferSamples`` fields, the teacher's actions (-1: none) and
    which rows are demonstrations."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None
    teacher_actions: th.Tensor  # (batch,) long
    demo: th.Tensor  # (batch,) bool


class TeacherReplayBuffer(ReplayBuffer):
    """SB3's ``ReplayBuffer`` with the teacher's actions and a demonstration store."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.teacher_actions = np.full((self.buffer_size, self.n_envs), -1, dtype=np.int64)
        self.demo_share = 0.0
        shape = (0, *self.obs_shape)
        self.demo_observations = np.zeros(shape, dtype=self.observations.dtype)
        self.demo_next_observations = np.zeros(shape, dtype=self.observations.dtype)
        self.demo_actions = np.zeros(0, dtype=np.int64)
        self.demo_rewards = np.zeros(0, dtype=np.float32)
        self.demo_dones = np.zeros(0, dtype=np.float32)

    @property
    def demonstrations(self) -> int:
        return len(self.demo_actions)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        teacher = [info.get("oracle_action") for info in infos]
        self.teacher_actions[self.pos] = [-1 if a is None else int(a) for a in teacher]
        super().add(obs, next_obs, action, reward, done, infos)

    def add_demonstrations(
        self,
        observations: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_observations: np.ndarray,
        dones: np.ndarray,
    ) -> None:
        """Store demonstration transitions (``dones``: 1 where the step *terminated* its
        episode; a time limit is not a termination, its next state is bootstrapped)."""
        n = len(actions)
        arrays = {"observations": observations, "rewards": rewards, "dones": dones}
        arrays["next_observations"] = next_observations
        for name, array in arrays.items():
            if len(array) != n:
                raise ValueError(f"demonstrations: {len(array)} {name} for {n} actions")
        self.demo_observations = np.concatenate([self.demo_observations, observations])
        self.demo_next_observations = np.concatenate(
            [self.demo_next_observations, next_observations]
        )
        self.demo_actions = np.concatenate([self.demo_actions, actions.astype(np.int64)])
        self.demo_rewards = np.concatenate([self.demo_rewards, rewards.astype(np.float32)])
        self.demo_dones = np.concatenate([self.demo_dones, dones.astype(np.float32)])

    def sample(self, batch_size: int, env: Any = None) -> TeacherSamples:  # type: ignore[override]
        n_demo = round(self.demo_share * batch_size) if self.demonstrations else 0
        n_agent = batch_size - n_demo
        if n_agent > 0 and (self.full or self.pos > 0):
            upper = self.buffer_size if self.full else self.pos
            agent = self._agent_samples(np.random.randint(0, upper, size=n_agent))
        else:  # nothing of the agent's yet (pretraining): all from the demonstrations
            n_demo, agent = batch_size, None
        parts = [p for p in (agent, self._demo_samples(n_demo) if n_demo else None) if p]
        joined = [np.concatenate(column) for column in zip(*parts, strict=True)]
        obs, actions, next_obs, dones, rewards, teacher, demo = joined
        return TeacherSamples(
            observations=self.to_torch(obs),
            actions=self.to_torch(actions.reshape(-1, 1)).long(),
            next_observations=self.to_torch(next_obs),
            dones=self.to_torch(dones.reshape(-1, 1)),
            rewards=self.to_torch(rewards.reshape(-1, 1)),
            discounts=None,
            teacher_actions=self.to_torch(teacher).long(),
            demo=self.to_torch(demo).bool(),
        )

    def _agent_samples(self, inds: np.ndarray) -> tuple[np.ndarray, ...]:
        envs = np.random.randint(0, high=self.n_envs, size=(len(inds),))
        dones = self.dones[inds, envs] * (1 - self.timeouts[inds, envs])
        return (
            self.observations[inds, envs],
            self.actions[inds, envs, 0].astype(np.int64),
            self.next_observations[inds, envs],
            dones.astype(np.float32),
            self.rewards[inds, envs].astype(np.float32),
            self.teacher_actions[inds, envs],
            np.zeros(len(inds), dtype=bool),
        )

    def _demo_samples(self, n: int) -> tuple[np.ndarray, ...]:
        inds = np.random.randint(0, self.demonstrations, size=n)
        return (
            self.demo_observations[inds],
            self.demo_actions[inds],
            self.demo_next_observations[inds],
            self.demo_dones[inds],
            self.demo_rewards[inds],
            self.demo_actions[inds],
            np.ones(n, dtype=bool),
        )
