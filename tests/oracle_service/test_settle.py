"""Settling a batch's answers at once: each recommendation built as ``model_construct`` builds
it, one latency for the items answered together, and the metrics counted per fallback flag."""

from __future__ import annotations

import asyncio
from typing import Any

from prometheus_client.parser import text_string_to_metric_families

from oracle_service.contract.schemas import Action, LinkStatus, Observation, Recommendation
from oracle_service.domain.chain import _recommendation
from oracle_service.links.base import Answer, Link, Pass, Query
from tests.conftest import distinct_observations
from tests.oracle_service.test_chain import make_chain

FIELDS: list[dict[str, Any]] = [
    {
        "action": 3, "label": "FASTER", "source": "surrogate", "confidence": 0.93,
        "prompt_id": None, "latency_ms": 1.25, "rationale": None, "fallback": False,
        "deferred": False, "unsafe": ["LANE_LEFT"],
    },
    {
        "action": 0, "label": "LANE_LEFT", "source": "claude", "confidence": 1.0,
        "prompt_id": "ab" * 32, "latency_ms": 0.0, "rationale": "a gap on the left",
        "fallback": True, "deferred": True, "unsafe": [],
    },
]  # fmt: skip


def test_a_recommendation_is_built_as_model_construct_builds_it() -> None:
    for fields in FIELDS:
        built = _recommendation(dict(fields))
        constructed = Recommendation.model_construct(**fields)
        assert type(built) is Recommendation
        assert built == constructed
        assert built.model_dump_json() == constructed.model_dump_json()
        assert built.model_fields_set == constructed.model_fields_set == set(fields)
        assert (built.__pydantic_extra__, built.__pydantic_private__) == (None, None)
        assert Recommendation.model_validate(built.model_dump()) == built
    # Each its own set of fields: setting one on one answer leaves the others alone.
    first, second = _recommendation(dict(FIELDS[0])), _recommendation(dict(FIELDS[0]))
    first.latency_ms = 9.0
    assert second.latency_ms == 1.25 and first.model_fields_set is not second.model_fields_set


class Picky(Link):
    """Answers the even items of a batch and fails on the odd ones (a fallback follows)."""

    name = "claude"
    teacher = True

    def status(self) -> LinkStatus:
        return LinkStatus(available=True, detail="fake")

    async def answer(self, query: Query) -> Answer | Pass:
        if int(query.observation.kinematics[0][1]) % 2 == 0:
            return Answer(action=Action.SLOWER, rationale="even")
        return Pass(reason="error", failed=True)


def test_a_batch_is_settled_together_and_counted_per_fallback(tmp_path) -> None:
    bodies = distinct_observations(40)
    for i, body in enumerate(bodies):
        body["kinematics"][0][1] = float(100 + i)
    observations = [Observation.model_validate(b) for b in bodies]
    chain, _ = make_chain(tmp_path, ["claude", "heuristic"], claude=Picky())
    answers = asyncio.run(chain.recommend_many(observations))
    sources = [a.source for a in answers]
    assert sources == ["claude", "heuristic"] * 20
    assert [a.fallback for a in answers] == [False, True] * 20
    for source in ("claude", "heuristic"):
        assert len({a.latency_ms for a in answers if a.source == source}) == 1
    assert chain.answer_counts == {"claude": 20, "heuristic": 20}
    text = chain.metrics.render().decode()
    counted = {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }
    assert counted[("oracle_answers_total", (("fallback", "false"), ("source", "claude")))] == 20
    assert counted[("oracle_answers_total", (("fallback", "true"), ("source", "heuristic")))] == 20
    for source in ("claude", "heuristic"):
        key = ("oracle_answer_latency_seconds_count", (("source", source),))
        assert counted[key] == 20
