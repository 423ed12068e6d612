"""What the agent's chosen actions become before the envs execute them: the jump-start's
guide and the shield.

* **Jump-start** (JSRL, Uchendu et al., ICML 2023): the oracle (the guide policy) drives the
  first ``h`` decisions of every episode and the agent the rest; ``h`` starts at
  ``jump_start`` and shrinks linearly to 0 over ``fraction`` of the run (JSRL's curriculum on
  a fixed schedule instead of its performance-triggered stages, so that every seed gets the
  same one). The guide's steps are stored in the replay buffer like the agent's.
* **Shield** (:mod:`trainer.teaching.shield`): an action the oracle marks unsafe is replaced.

Both need the oracle's answer for a state *before* the action for it goes out, so a shaping
wrapper with a :class:`Guide` asks as soon as a state exists and waits for the answer when the
actions are sent (without one it sends the request beside the env step).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from trainer.teaching.schedule import decayed
from trainer.teaching.shield import shielded


class Guide:
    """Turns the agent's actions into the executed ones, env by env; counts what it did."""

    def __init__(
        self,
        n_envs: int,
        *,
        jump_start: int = 0,  # [decisions] guided at the start of an episode, at first
        total_steps: int = 1,  # [steps] of the run (all envs), for the schedule
        fraction: float = 0.5,  # share of the run over which the guided decisions shrink to 0
        shield: bool = False,
    ) -> None:
        if jump_start < 0 or total_steps < 1:
            raise ValueError(
                f"jump_start >= 0 and total_steps >= 1, got {jump_start}, {total_steps}"
            )
        self.jump_start = jump_start
        self.total_steps = total_steps
        self.fraction = fraction
        self.shield = shield
        self.steps = 0  # env steps taken so far in the run (restored on resume)
        self.decisions = np.zeros(n_envs, dtype=np.int64)  # of each env's current episode
        self.guided = 0  # decisions the guide drove
        self.shielded = 0  # actions the shield replaced

    def horizon(self) -> int:
        """Decisions the guide drives at the start of an episode, at this point of the run."""
        if not self.jump_start:
            return 0
        return round(decayed(self.jump_start, self.steps / self.total_steps, self.fraction))

    def act(
        self, actions: np.ndarray, answers: Sequence[Mapping[str, Any] | None] | None
    ) -> np.ndarray:
        """The actions to execute for the agent's ``actions`` (the oracle's ``answers`` for
        the states they are taken in; None: it gave none, the agent's actions go)."""
        executed = np.array(actions, copy=True).reshape(-1)
        h = self.horizon()
        for i in range(len(executed)):
            answer = answers[i] if answers is not None else None
            if answer is None:
                continue
            action = int(executed[i])
            if self.decisions[i] < h:
                action = int(answer["action"])
                self.guided += 1
            if self.shield:
                safe = shielded(action, answer)
                self.shielded += safe != action
                action = safe
            executed[i] = action
        self.steps += len(executed)
        return executed

    def stepped(self, dones: np.ndarray) -> None:
        """After a vector step: count the decision, restart the episodes that ended."""
        self.decisions += 1
        self.decisions[np.asarray(dones, dtype=bool)] = 0

    def stats(self) -> dict[str, Any]:
        return {
            "teach_steps": self.steps,
            "guided": self.guided,
            "guide_horizon": self.horizon(),
            "shielded": self.shielded,
        }

    def restore(self, stats: Mapping[str, Any]) -> None:
        self.steps = int(stats.get("teach_steps", 0))
        self.guided = int(stats.get("guided", 0))
        self.shielded = int(stats.get("shielded", 0))
