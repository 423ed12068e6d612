"""DQN taught by the oracle: the losses of demonstrations and distillation, the executed action
in the replay buffer, and pretraining on demonstrations.

:class:`TeachingDQN` is :class:`trainer.overlap.OverlappedDQN` (SB3's DQN, its gradient step
overlapped with the env step) with three changes, each off unless its option is set:

* **the action stored is the action executed** (``info["executed_action"]`` of the shaping
  wrapper, where a shield or the jump-start's guide replaced the agent's choice): the buffer
  holds what happened (post-posed shielding, Alshiekh et al. 2018; JSRL's guide steps,
  Uchendu et al., ICML 2023);
* **demonstrations** (DQfD, Hester et al., AAAI 2018): batches draw a decaying share from
  the stored demonstrations (:class:`trainer.teaching.buffer.TeacherReplayBuffer`), and on
  them the large-margin loss ``max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)`` (``l = margin`` for
  ``a != a_E``, else 0) is added to the TD loss; :meth:`TeachingDQN.pretrain` takes gradient
  steps on the demonstrations alone before the agent acts. (DQfD's n-step return and L2 term
  are left out: the thesis's DQN has neither.)
* **distillation** (as in LLM4Teach, Zhou et al. 2023): ``TD + lambda_t * CE(softmax(Q / tau),
  a_oracle)`` over the batch's transitions that have a teacher action, ``lambda_t`` decaying
  linearly to 0 over ``teach_fraction`` of the run.

With neither loss on, a gradient step is SB3's own ``DQN.train``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from trainer.overlap import OverlappedDQN
from trainer.teaching.buffer import TeacherReplayBuffer, TeacherSamples
from trainer.teaching.schedule import decayed


@dataclass(frozen=True)
class Losses:
    """The teaching losses' settings (``TrainConfig``'s fields of the same meaning)."""

    demo_share: float = 0.0  # share of a batch from the demonstrations at the start
    demo_margin: float = 0.8  # l(a_E, a) for a != a_E
    demo_weight: float = 1.0  # weight of the large-margin loss
    distill_weight: float = 0.0  # lambda_0
    distill_temperature: float = 1.0  # tau
    fraction: float = 0.5  # share of the run over which demo_share and lambda decay to 0

    @property
    def active(self) -> bool:
        return self.demo_share > 0 or self.distill_weight > 0


class TeachingDQN(OverlappedDQN):
    """OverlappedDQN with the teaching losses of :class:`Losses` (module docstring)."""

    losses: Losses = Losses()

    def _store_transition(
        self,
        replay_buffer: Any,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        executed = [info.get("executed_action") for info in infos]
        if any(a is not None for a in executed):
            buffer_action = np.array(buffer_action, copy=True)
            for i, a in enumerate(executed):
                if a is not None:
                    buffer_action[i] = a
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def _gradient_steps(self, gradient_steps: int, batch_size: int) -> None:
        if not self.losses.active or not isinstance(self.replay_buffer, TeacherReplayBuffer):
            DQN.train(self, gradient_steps, batch_size)
            return
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        progress = 1.0 - self._current_progress_remaining
        share = decayed(self.losses.demo_share, progress, self.losses.fraction)
        lam = decayed(self.losses.distill_weight, progress, self.losses.fraction)
        parts = [self._step(batch_size, share, lam) for _ in range(gradient_steps)]
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key in parts[0]:
            self.logger.record(f"train/{key}", float(np.mean([p[key] for p in parts])))
        self.logger.record("teach/demo_share", share)
        self.logger.record("teach/distill_lambda", lam)

    def _step(self, batch_size: int, share: float, lam: float) -> dict[str, float]:
        """One gradient step of TD + margin (demonstrations) + lambda * distillation."""
        buffer = self.replay_buffer
        if not isinstance(buffer, TeacherReplayBuffer):
            raise TypeError(f"the teaching losses need a TeacherReplayBuffer, got {buffer!r}")
        buffer.demo_share = share
        data: TeacherSamples = buffer.sample(batch_size)
        with th.no_grad():
            next_q, _ = self.q_net_target(data.next_observations).max(dim=1)
            target = data.rewards + (1 - data.dones) * self.gamma * next_q.reshape(-1, 1)
        q = self.q_net(data.observations)
        td = F.smooth_l1_loss(th.gather(q, dim=1, index=data.actions), target)
        loss, out = td, {"loss": 0.0, "td_loss": float(td.item())}
        if data.demo.any() and self.losses.demo_weight > 0:
            qd, expert = q[data.demo], data.actions[data.demo]
            margins = th.full_like(qd, self.losses.demo_margin).scatter(1, expert, 0.0)
            margin = ((qd + margins).max(dim=1).values - qd.gather(1, expert).squeeze(1)).mean()
            loss = loss + self.losses.demo_weight * margin
            out["margin_loss"] = float(margin.item())
        taught = data.teacher_actions >= 0
        if lam > 0 and taught.any():
            logits = q[taught] / self.losses.distill_temperature
            distill = F.cross_entropy(logits, data.teacher_actions[taught])
            loss = loss + lam * distill
            out["distill_loss"] = float(distill.item())
        self.policy.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
        self.policy.optimizer.step()
        out["loss"] = float(loss.item())
        return out

    def pretrain(self, steps: int, batch_size: int) -> None:
        """``steps`` gradient steps on the demonstrations alone (TD + margin; the target
        network copied every ``target_update_interval`` of them), before the agent acts."""
        buffer = self.replay_buffer
        if steps <= 0 or not isinstance(buffer, TeacherReplayBuffer) or not buffer.demonstrations:
            return
        self.policy.set_training_mode(True)
        lam = self.losses.distill_weight
        for k in range(1, steps + 1):
            self._step(batch_size, 1.0, lam)
            if k % self.target_update_interval == 0:
                polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), 1.0)
        polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), 1.0)
        self.policy.set_training_mode(False)
