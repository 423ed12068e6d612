"""Which of a run's teacher calls its method uses: the calls whose answers its learning reads.

Every arm that asks the oracle asks it at every training step (the shaping wrapper asks for
each state, so that every run of a study has the same answers and the same agreement figures),
and every answer from the teacher's link is a paid call (:mod:`trainer.study.collect`). Not
every method reads every answer:

=====================  ==================================================================
match (``rl+llm``),    every step's answer: the reward term, the look-back potential, the
advice, the shield     ``unsafe`` list the executed action is checked against
jump-start (JSRL)      the answers of the decisions the guide drove: ``guided`` in the run's
                       ``progress.json`` (:class:`trainer.teaching.guide.Guide`)
demonstrations         the demonstration steps' answers (``demonstrations.npz``, one call a
(DQfD)                 step); the training steps' answers go to no loss (the margin loss is
                       on demonstration samples only)
distillation           the answers of the transitions collected while ``lambda_t > 0``: the
                       first ``teach_fraction`` of the run's steps (``TrainConfig``; lambda
                       falls linearly to 0 there, :func:`trainer.teaching.schedule.decayed`)
rl, rl+placebo         none (they ask no oracle)
=====================  ==================================================================

A combination uses the union: every step when one of its parts does; else its demonstrations
plus the larger of its distillation window and its guided decisions (the guide drives only
while its horizon is above 0, inside the same first ``teach_fraction`` of the run, so the
window holds them).

:func:`used_calls` counts them, **exact** or **at most**:

* every-step methods and demonstrations: exact (every paid answer of theirs is read);
* the guided decisions: exact as steps, but a guided step the oracle's cache answered was no
  paid call; the count is at most the paid ones' when the run's cache answered any;
* the distillation window: at most, since a transition of the window may leave the replay
  buffer, or never be sampled, before lambda reaches 0.

A count is never above the run's own paid calls of that kind (``min`` with them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from trainer.config import TrainConfig

EXACT, AT_MOST = "exact", "at most"


@dataclass(frozen=True)
class Usage:
    """The teacher calls a run's method uses, and whether the count is exact or a bound."""

    calls: int
    count: str  # EXACT or AT_MOST

    @property
    def exact(self) -> bool:
        return self.count == EXACT


def every_step(config: TrainConfig) -> bool:
    """Whether the method reads every training step's answer (match, advice, the shield)."""
    return config.shaping in ("oracle", "advice") or config.shield


def distill_window(config: TrainConfig) -> int:
    """[steps] of the run collected while the distillation weight is above 0: lambda_t is
    ``distill_weight * (1 - t / (teach_fraction * timesteps))``, 0 from ``t = teach_fraction *
    timesteps`` on; 0 without distillation."""
    if config.distill_weight <= 0:
        return 0
    return math.ceil(config.teach_fraction * config.timesteps)


def used_calls(
    config: TrainConfig,
    progress: Mapping[str, Any],
    training_calls: int,
    demo_calls: int = 0,
    cache_answers: int = 0,
) -> Usage:
    """The teacher calls of a run (``config``, its ``progress.json``) that its method uses:
    ``training_calls`` the paid answers of its training steps, ``demo_calls`` its
    demonstrations', ``cache_answers`` the training steps its oracle's cache answered (module
    docstring)."""
    if training_calls < 0 or demo_calls < 0:
        raise ValueError(f"calls must be >= 0, got {training_calls} and {demo_calls}")
    if not config.asks_oracle:
        return Usage(0, EXACT)
    if every_step(config):
        return Usage(training_calls + demo_calls, EXACT)
    window = distill_window(config)
    guided = int(progress.get("guided", 0) or 0) if config.jump_start > 0 else 0
    used = min(max(window, guided), training_calls)
    bound = window > 0 or (guided > 0 and cache_answers > 0)
    return Usage(used + demo_calls, AT_MOST if bound else EXACT)
