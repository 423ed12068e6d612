"""The fake LLM's mind: the heuristic driver, with a fixed share of prompts answered otherwise."""

from __future__ import annotations

import hashlib
import threading
from typing import Any

from oracle_service.heuristic import decide
from oracle_service.prompts import build_prompt
from oracle_service.scene import analyse
from oracle_service.schemas import ACTION_NAMES, Observation


class NoisyTeacher:
    """The fake LLM's mind: the heuristic's action for a prompt, replaced by another action for
    a ``noise`` share of prompts (chosen by a hash of the prompt's text).

    The fake server sees only the prompt's text, so every observation is registered first
    (:meth:`register`, by whoever sends it to the oracle): the teacher keeps the answer under a
    digest of the user part of its prompt, exactly what the ``claude`` link sends.
    """

    def __init__(self, noise: float, seed: int = 0) -> None:
        if not 0.0 <= noise <= 1.0:
            raise ValueError(f"--noise must be in [0, 1], got {noise}")
        self.noise = noise
        self.seed = seed
        self._answers: dict[bytes, int] = {}
        self._lock = threading.Lock()
        self.unknown = 0  # prompts the fake was asked but nobody registered (must stay 0)

    def register(self, body: dict[str, Any]) -> tuple[int, int]:
        """``(heuristic action, LLM action)`` of one oracle request body."""
        scene = analyse(Observation.model_validate(body))
        clean = int(decide(scene).action)
        user = build_prompt(scene, body.get("prompt", "full")).user
        digest = hashlib.sha256(f"{self.seed}\n{user}".encode()).digest()
        draw = int.from_bytes(digest[:8], "big")
        answer = clean
        if (draw % 1_000_000) < self.noise * 1_000_000:
            answer = (clean + 1 + (draw // 1_000_000) % (len(ACTION_NAMES) - 1)) % len(ACTION_NAMES)
        with self._lock:
            self._answers[hashlib.sha256(user.encode()).digest()] = answer
        return clean, answer

    def __call__(self, system: str, user: str) -> str:
        with self._lock:
            answer = self._answers.get(hashlib.sha256(user.encode()).digest())
            if answer is None:
                self.unknown += 1
        if answer is None:
            return "I do not recognise this scene."  # unparsable: the link fails, and it shows
        reason = "Weighing the gaps and speeds around the ego vehicle."
        return f"{reason}\nFinal decision: {ACTION_NAMES[answer]}"
