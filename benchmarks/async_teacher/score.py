"""Agreement: the share of training steps whose served answer equals the teacher's answer for
that step's prompt.

The teacher is a pure function of the prompt text (:class:`fakes.teacher.PromptTeacher`), so
"what the teacher answers" is known for every step, asked or not: the prompt is rebuilt from the
recorded request exactly as the oracle builds it (``oracle_service.domain.prompts.build_prompt`` of
the request's scene, in the request's variant) and given to the teacher. A step the trainer
trained on without an answer (action ``-1``) counts as a disagreement.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from oracle_service.contract.schemas import ACTION_NAMES, Observation
from oracle_service.domain.prompts import build_prompt
from oracle_service.domain.scene import analyse

Decide = Callable[[str], int]
"""``user text -> action index``: a teacher's decision for a prompt's user part."""


def prompt_teacher(profile: str) -> Decide:
    from fakes.teacher import PromptTeacher

    teacher = PromptTeacher(profile)

    def decide(user: str) -> int:
        return ACTION_NAMES.index(str(teacher.decide(user).action))

    return decide


def teacher_actions(observations: Iterable[str], decide: Decide) -> list[int]:
    """The teacher's action for each recorded request body (JSON text), memoised by prompt."""
    memo: dict[str, int] = {}
    out = []
    for text in observations:
        body = json.loads(text)
        observation = Observation.model_validate(body)
        user = build_prompt(analyse(observation), observation.prompt).user
        action = memo.get(user)
        if action is None:
            action = memo[user] = decide(user)
        out.append(action)
    return out


def heuristic_actions(observations: Iterable[str]) -> list[int]:
    """The heuristic driver's action for each recorded request body (JSON text): how far the
    teacher is from it on these states (the free labels' teacher)."""
    from oracle_service.domain.heuristic import decide

    return [
        int(decide(analyse(Observation.model_validate_json(text))).action) for text in observations
    ]


def agreement(served: Sequence[int], truth: Sequence[int]) -> float:
    if len(served) != len(truth):
        raise ValueError(f"{len(served)} served answers for {len(truth)} teacher answers")
    if not served:
        return float("nan")
    return sum(int(s) == int(t) for s, t in zip(served, truth, strict=True)) / len(served)


def breakdown(frame: Any, truth: Sequence[int]) -> dict[str, Any]:
    """Agreement overall, by who answered, and per window of ``len / 10`` steps."""
    served = frame["action"].astype(int).tolist()
    sources = [
        f"{s} (deferred)" if d else str(s)
        for s, d in zip(frame["source"], frame["deferred"], strict=True)
    ]
    by_source: dict[str, list[int]] = {}
    for source, s, t in zip(sources, served, truth, strict=True):
        by_source.setdefault(source, []).append(int(s == t))
    windows = []
    n = len(served)
    size = max(n // 10, 1)
    for start in range(0, n, size):
        part = slice(start, min(start + size, n))
        windows.append(
            {
                "steps": f"{frame['step'].iloc[part.start]}..{frame['step'].iloc[part.stop - 1]}",
                "agreement": agreement(served[part], truth[part]),
                "sources": dict(Counter(sources[part])),
            }
        )
    return {
        "steps": n,
        "agreement": agreement(served, truth),
        "by_source": {
            k: {"steps": len(v), "agreement": sum(v) / len(v)} for k, v in sorted(by_source.items())
        },
        "sources": dict(Counter(sources)),
        "windows": windows,
    }


def model_agreement(model_path: Any, observations: Sequence[str], truth: Sequence[int]) -> float:
    """Agreement of a surrogate model file served alone (its most probable action at every
    step: a chain ``surrogate,heuristic`` at threshold 0) on the recorded steps."""
    from oracle_service.domain.features import Batch
    from oracle_service.surrogate_model import load

    model = load(model_path)
    served: list[int] = []
    chunk = 4096
    for start in range(0, len(observations), chunk):
        batch = Batch.of(
            [Observation.model_validate_json(o) for o in observations[start : start + chunk]]
        )
        actions, _ = model.predict(batch)
        served += [int(a) for a in actions]
    return agreement(served, truth)
