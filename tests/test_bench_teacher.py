"""The fake LLM's mind in ``benchmarks.llm_calls.teacher``: the heuristic, with a fixed share of
prompts answered otherwise, the same answer every time a prompt comes back."""

from __future__ import annotations

import pytest

from benchmarks._util import observations
from benchmarks.llm_calls.teacher import NoisyTeacher
from oracle_service.parsing import parse_action
from oracle_service.prompts import build_prompt
from oracle_service.scene import analyse
from oracle_service.schemas import Observation


@pytest.fixture(scope="module")
def bodies() -> list[dict]:
    return observations(300, seed=11, last_action=None)


def user_text(body: dict) -> str:
    return build_prompt(analyse(Observation.model_validate(body)), "full").user


def test_noise_share_is_as_asked_and_answers_repeat(bodies: list[dict]) -> None:
    teacher = NoisyTeacher(0.10, seed=0)
    pairs = [teacher.register(b) for b in bodies]
    changed = sum(clean != llm for clean, llm in pairs) / len(pairs)
    assert 0.05 <= changed <= 0.16  # 10% of 300, binomial spread
    assert [teacher.register(b) for b in bodies] == pairs  # a function of the prompt
    for body, (_, llm) in zip(bodies[:40], pairs[:40], strict=True):
        assert int(parse_action(teacher("system", user_text(body)))) == llm
    assert teacher.unknown == 0
    # Another seed replaces other prompts; no noise gives the heuristic itself.
    other = [NoisyTeacher(0.10, seed=1).register(b) for b in bodies]
    assert other != pairs and [c for c, _ in other] == [c for c, _ in pairs]
    assert all(c == a for c, a in (NoisyTeacher(0.0).register(b) for b in bodies))


def test_an_unregistered_prompt_gets_an_unparsable_answer_and_is_counted() -> None:
    teacher = NoisyTeacher(0.1)
    from oracle_service.parsing import UnparsableAnswer

    with pytest.raises(UnparsableAnswer):
        parse_action(teacher("system", "a scene nobody registered"))
    assert teacher.unknown == 1
    with pytest.raises(ValueError, match="--noise"):
        NoisyTeacher(1.5)
