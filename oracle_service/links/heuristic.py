"""The ``heuristic`` link: the rule-based careful driver of :mod:`oracle_service.domain.heuristic`.

It always answers, so it ends the default chain, and offline it stands in for the LLM.
"""

from __future__ import annotations

from oracle_service.contract.schemas import LinkStatus
from oracle_service.domain import heuristic
from oracle_service.links.base import Answer, Link, Pass, Query

# Part of the cache key: bump it whenever the driver's rules change, so that answers cached
# under the old rules are not served for the new ones.
MODEL = "heuristic-v2"


class HeuristicLink(Link):
    name = "heuristic"
    teacher = True
    reads = "scene"

    @property
    def model(self) -> str:
        return MODEL

    @property
    def available(self) -> bool:
        return True

    def status(self) -> LinkStatus:
        return LinkStatus(available=True, detail=f"rule-based driver ({MODEL})")

    async def answer(self, query: Query) -> Answer | Pass:
        decision = heuristic.decide(query.scene)
        return Answer(action=decision.action, confidence=1.0, rationale=decision.reason)
