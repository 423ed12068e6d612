"""The safety shield: an action the oracle marks unsafe is replaced before it is executed.

Every answer of the oracle names the actions its scene analysis finds unsafe (the wire
contract's ``unsafe``: action names, never all five). The shield is *post-posed* (Alshiekh et
al., "Safe Reinforcement Learning via Shielding", AAAI 2018): the agent picks its action, the
shield lets it through when it is not marked, and otherwise executes the oracle's
recommendation, or, when that one is marked too, the first unmarked action of
:data:`SAFEST_FIRST`. In training the replay buffer stores the action executed, so the agent
learns the value of what happened. The same rule serves training (``trainer.train --shield``)
and evaluation (``trainer.evaluate --shield``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from oracle_service.contract.schemas import ACTION_NAMES

# When the recommendation is unsafe too: the most conservative action that is not marked
# (braking first, then holding, then the lane changes, speeding up last).
SAFEST_FIRST = tuple(
    ACTION_NAMES.index(name) for name in ("SLOWER", "IDLE", "LANE_RIGHT", "LANE_LEFT", "FASTER")
)


def unsafe_actions(answer: Mapping[str, Any] | None) -> frozenset[int]:
    """The action indices an oracle answer marks unsafe (none for a missing answer)."""
    if answer is None:
        return frozenset()
    names = answer.get("unsafe") or ()
    unknown = [n for n in names if n not in ACTION_NAMES]
    if unknown:
        raise ValueError(f"the oracle's answer marks unknown action(s) {unknown} unsafe")
    return frozenset(ACTION_NAMES.index(n) for n in names)


def shielded(action: int, answer: Mapping[str, Any] | None) -> int:
    """The action to execute for the agent's ``action`` in a state the oracle answered
    ``answer`` for: ``action`` itself unless it is marked unsafe (no answer: no shield)."""
    unsafe = unsafe_actions(answer)
    if action not in unsafe:
        return action
    recommended = int(answer["action"]) if answer is not None else action
    if recommended not in unsafe:
        return recommended
    return next((a for a in SAFEST_FIRST if a not in unsafe), action)
