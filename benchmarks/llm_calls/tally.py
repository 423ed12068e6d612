"""Who answered each shaped step, and whether that matches the LLM and the heuristic."""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from benchmarks.llm_calls.teacher import NoisyTeacher
from trainer.client import OracleClient

SOURCES = ("cache", "surrogate", "surrogate (guess)", "claude")
"""Who may answer a step of the chain ``cache,surrogate,claude`` (a low-confidence surrogate
answer, given when the budget is spent, counts as a guess)."""


@dataclass
class Tally:
    """Every shaped step: who answered, and whether that matches the LLM and the heuristic."""

    sources: Counter[str] = field(default_factory=Counter)
    steps: int = 0
    not_asked: int = 0
    agree_llm: int = 0
    agree_heuristic: int = 0
    confident: int = 0  # surrogate answers above the threshold
    confident_agree_llm: int = 0
    llm_answers_matching: int = 0  # sanity: an LLM answer equals the teacher's
    llm_answers: int = 0
    misses: int = 0
    windows: list[dict[str, Any]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, rec: dict[str, Any], clean: int, llm: int) -> None:
        source = rec["source"]
        if source == "surrogate" and rec["fallback"]:
            source += " (guess)"
        with self.lock:
            self.steps += 1
            self.sources[source] += 1
            if rec["source"] == "claude":
                self.llm_answers += 1
                self.llm_answers_matching += rec["action"] == llm
                return
            self.not_asked += 1
            self.agree_llm += rec["action"] == llm
            self.agree_heuristic += rec["action"] == clean
            if source == "surrogate":
                self.confident += 1
                self.confident_agree_llm += rec["action"] == llm


class RecordingClient(OracleClient):
    """An :class:`OracleClient` that registers every body with the teacher before sending it
    and tallies every answer (the trainer's wrapper uses it unchanged)."""

    def __init__(self, *args: Any, teacher: NoisyTeacher, tally: Tally, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.teacher = teacher
        self.tally = tally

    def recommend_batch(self, observations: list[dict[str, Any]]) -> list[dict[str, Any]]:
        truth = [self.teacher.register(body) for body in observations]
        try:
            recs = super().recommend_batch(observations)
        except Exception:
            with self.tally.lock:
                self.tally.misses += len(observations)
            raise
        for rec, (clean, llm) in zip(recs, truth, strict=True):
            self.tally.add(rec, clean, llm)
        return recs


def window(last: dict[str, Any], now: dict[str, Any]) -> dict[str, Any]:
    steps = now["steps"] - last["steps"]
    return {
        "steps": f"{last['steps']}..{now['steps']}",
        "llm_calls": now["calls"] - last["calls"],
        **{k: (now.get(k, 0) - last.get(k, 0)) / max(steps, 1) for k in SOURCES},
    }
