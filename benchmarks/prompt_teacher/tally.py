"""How often a teacher answers as the heuristic over a set of states, and what the rest are."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from typing import Any

from benchmarks.prompt_teacher.diagnose import KINDS, heuristic_action, kind
from fakes.teacher import PromptTeacher
from oracle_service.contract.schemas import Observation
from oracle_service.domain.prompts import build_prompt
from oracle_service.domain.scene import analyse

Body = dict[str, Any]
PROFILES = ("careful", "assertive")
UNDIAGNOSED = "roundabout (not diagnosed)"  # the diagnosis knows the highway's geometry only


class Tally:
    """Agreement of one teacher with the heuristic, the confusion of the disagreements
    (``"HEURISTIC->TEACHER"``) and, when ``diagnose``, their kinds (:mod:`.diagnose`)."""

    def __init__(self, profile: str, variant: str, diagnose: bool) -> None:
        self.teacher = PromptTeacher(profile)
        self.variant = variant
        self.diagnose = diagnose
        self.states = 0
        self.agree = 0
        self.confusion: Counter[str] = Counter()
        self.kinds: Counter[str] = Counter()

    def action(self, body: Body) -> str:
        scene = analyse(Observation.model_validate(body))
        return self.teacher.decide(build_prompt(scene, self.variant).user).action

    def add(self, body: Body, heuristic: str | None = None) -> None:
        """Count one state; ``heuristic`` is the heuristic's action there when already known."""
        heuristic = heuristic or heuristic_action(body)
        mine = self.action(body)
        self.states += 1
        if mine == heuristic:
            self.agree += 1
            return
        self.confusion[f"{heuristic}->{mine}"] += 1
        if self.diagnose:
            self.kinds[kind(body, mine) if body["env"] == "highway" else UNDIAGNOSED] += 1

    def counts(self) -> dict[str, Any]:
        """The raw counts (a record's ``visited`` entry); :func:`report` adds them up."""
        return {
            "states": self.states,
            "agree": self.agree,
            "confusion": dict(self.confusion),
            "kinds": dict(self.kinds),
        }


def tallies(variant: str) -> dict[str, Tally]:
    """One tally per profile; the careful one diagnoses its disagreements."""
    return {p: Tally(p, variant, diagnose=p == "careful") for p in PROFILES}


def report(counts: Iterable[dict[str, Any]], diagnose: bool) -> dict[str, Any]:
    """Match and disagreement rate, confusion and kinds over the summed ``counts``."""
    states = agree = 0
    confusion: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    for c in counts:
        states += c["states"]
        agree += c["agree"]
        confusion.update(c["confusion"])
        kinds.update(c["kinds"])
    rate = agree / max(states, 1)
    out: dict[str, Any] = {
        "states": states,
        "match_rate": rate,
        "disagreement_rate": 1.0 - rate,
        "confusion": dict(confusion.most_common()),
    }
    if diagnose:
        out["disagreement_kinds"] = {k: kinds[k] for k in (*KINDS, UNDIAGNOSED) if kinds[k]}
    return out
