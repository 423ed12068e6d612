"""What the highway and the roundabout drivers share: the answer they give."""

from __future__ import annotations

import math
from dataclasses import dataclass

from oracle_service.contract.schemas import Action

INF = math.inf


@dataclass(frozen=True, slots=True)
class Decision:
    """The heuristic's answer: an action and a short sentence saying why."""

    action: Action
    reason: str
