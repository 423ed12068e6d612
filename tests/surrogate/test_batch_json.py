"""A batch the surrogate answers first is held as arrays until its response (issue 27, item 7):
the chain's held answers are each item's answer as the item-by-item walk gives it, and the
response's bytes are those pydantic writes for the same answers, numbers at the edges of their
spelling included. In process: no server."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from oracle_service.contract.schemas import BatchResponse, Observation
from oracle_service.domain.batch_answers import BatchAnswers, Held
from oracle_service.domain.chain import ChainConfig
from oracle_service.domain.stacked import Stacked
from oracle_service.http.batch_body import read_batch
from oracle_service.links.surrogate import SurrogateLink
from tests.oracle_service.test_chain import make_chain
from tests.surrogate.test_batch_stacked import random_bodies, without_latency

pytestmark = pytest.mark.anyio


def pydantic_json(answers: BatchAnswers) -> bytes:
    return BatchResponse(items=answers.recommendations()).model_dump_json().encode()


@pytest.mark.parametrize("threshold", [0.0, 0.6])
async def test_held_answers_are_the_walks_and_their_json_pydantics(
    tmp_path: Path, model_file: Path, threshold: float
) -> None:
    bodies = random_bodies(200, seed=4)  # some roundabouts: the surrogate passes on them
    stack = read_batch(json.dumps({"items": bodies}).encode()).items
    assert isinstance(stack, Stacked)
    surrogate = SurrogateLink()
    surrogate.load(model_file)
    config = ChainConfig(("surrogate", "heuristic"), surrogate_min_confidence=threshold)
    chain, _ = make_chain(tmp_path / "held", ["surrogate", "heuristic"], surrogate=surrogate)
    answers = await chain.answer_batch(stack, config)
    walked, _ = make_chain(tmp_path / "walked", ["surrogate", "heuristic"], surrogate=surrogate)
    alone = await walked.recommend_many([Observation.model_validate(b) for b in bodies], config)

    held = answers.held
    assert held is not None
    highway = [k for k, b in enumerate(bodies) if b["env"] == "highway"]
    sure = [k for k in highway if alone[k].source == "surrogate" and not alone[k].fallback]
    assert held.index.tolist() == sure
    if threshold == 0.0:
        assert sure == highway  # every highway item held
    else:
        assert 0 < len(sure) < len(highway)  # some go on to the heuristic
    got = [without_latency(a.model_dump()) for a in answers.recommendations()]
    assert got == [without_latency(a.model_dump()) for a in alone]
    assert chain.answer_counts == walked.answer_counts
    assert answers.json() == pydantic_json(answers)
    assert json.loads(answers.json())["items"] == [a.model_dump(mode="json") for a in
                                                   answers.recommendations()]  # fmt: skip


def test_numbers_are_spelt_as_pydantic_spells_them() -> None:
    confidences = [1e-7, 0.1, 1.0, 0.0, 5e-324, 0.30000000000000004, 2 / 3, 1 - 1e-16]
    for latency in (1e-5, 0.0, 12.5, 1e16, 123456.789):
        held = Held(
            "surrogate",
            np.arange(len(confidences), dtype=np.intp),
            np.arange(len(confidences), dtype=np.int64) % 5,
            np.array(confidences),
            np.array([0, 1, 31 - 16, 2, 12, 8, 0, 5], dtype=np.int64),
            latency,
        )
        answers = BatchAnswers(len(confidences), held, [], [])
        assert answers.json() == pydantic_json(answers)
    with pytest.raises(ValueError, match="do not add up"):
        BatchAnswers(len(confidences) + 1, held, [], [])
