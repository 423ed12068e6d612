"""``unsafe`` on the wire: every answer carries the scene analysis' unsafe actions, whichever link
answered (cache, heuristic, Claude and an OpenAI-compatible LLM through the wire-level fakes, the
surrogate), for fallback and deferred answers, one by one and in batches.

The app runs in-process on the test's event loop (``tests.oracle_service.test_llm.oracle``); the
fakes run on loopback. The real process is in ``test_server.py``.
"""

from __future__ import annotations

import pytest

from fakes import FakeAnthropic, FakeOpenAI
from oracle_service.contract.schemas import ACTION_NAMES, Action, LinkStatus, Observation
from oracle_service.domain.heuristic.safety import unsafe_actions
from oracle_service.domain.scene import analyse
from oracle_service.links.base import Answer, Link, Pass, Query
from tests.conftest import highway_obs
from tests.helpers.llm import ADMIN, DECIDE, claude_settings, llm_app
from tests.oracle_service.test_chain import make_chain

pytestmark = pytest.mark.anyio

# 10 m behind a leader 10 m/s slower: nearly everything is unsafe (never all five).
CRITICAL = highway_obs(others=[[1.0, 15.0, 0.0, -10.0, 0.0]], last_action="IDLE")
# 15 m behind a leader 5 m/s slower: only speeding up is unsafe.
FOLLOWING = highway_obs(others=[[1.0, 20.0, 0.0, -5.0, 0.0]], last_action="IDLE")
EMPTY = highway_obs(others=[], last_action="IDLE")
# Merging in front of a ring vehicle that reaches the ego's entry when it does.
ROUNDABOUT = {
    "env": "roundabout",
    "kinematics": [[1.0, 2.0, 32.0, 0.0, -8.0], [1.0, 13.2, -13.5, -11.6, 17.5]],
    "ego_lane": 0,
    "vehicle_lanes": [0, 1],
}


def expected(body: dict) -> list[str]:
    return unsafe_actions(analyse(Observation(**body)))


async def test_the_bodies_cover_the_cases() -> None:
    assert len(expected(CRITICAL)) == 4
    assert expected(FOLLOWING) == ["FASTER"]
    assert expected(EMPTY) == []
    assert "IDLE" in expected(ROUNDABOUT)


def check(answer: dict, body: dict) -> None:
    """``answer`` carries ``body``'s unsafe actions, well formed."""
    unsafe = answer["unsafe"]
    assert unsafe == expected(body)
    assert len(unsafe) < len(ACTION_NAMES) and unsafe == sorted(unsafe, key=ACTION_NAMES.index)


async def test_heuristic_cache_and_batch_answers_carry_it(tmp_path) -> None:
    async with llm_app(tmp_path, chain="cache,heuristic") as (http, _app):
        bodies = [CRITICAL, FOLLOWING, EMPTY, ROUNDABOUT]
        for source in ("heuristic", "cache"):
            for body in bodies:
                answer = (await http.post("/recommend", json=body)).json()
                assert answer["source"] == source
                check(answer, body)
        batch = (await http.post("/recommend/batch", json={"items": bodies * 3})).json()["items"]
        assert {a["source"] for a in batch} == {"cache"}
        for answer, body in zip(batch, bodies * 3, strict=True):
            check(answer, body)
        # A fresh batch is answered by the heuristic, item by item.
        fresh = [highway_obs(others=[[1.0, 15.0 + i, 0.0, -10.0, 0.0]]) for i in range(5)]
        batch = (await http.post("/recommend/batch", json={"items": fresh})).json()["items"]
        assert {a["source"] for a in batch} == {"heuristic"}
        for answer, body in zip(batch, fresh, strict=True):
            check(answer, body)


async def test_an_llm_answer_gets_the_same_analysis(tmp_path) -> None:
    # Claude says SLOWER, and SLOWER is among the unsafe actions here: the analysis is the
    # service's, not the answerer's.
    with (
        FakeAnthropic(answer=DECIDE) as claude,
        FakeOpenAI(answer="Keep going.\nFinal decision: IDLE") as groq,
    ):
        settings = claude_settings(
            claude, openai_base_url=groq.base_url, openai_api_key="gsk", openai_model="llama-3"
        )
        async with llm_app(tmp_path, **settings) as (http, _app):
            answer = (await http.post("/recommend", json=CRITICAL)).json()
            assert (answer["source"], answer["label"]) == ("claude", "SLOWER")
            assert "SLOWER" in answer["unsafe"]
            check(answer, CRITICAL)
            batch = await http.post("/recommend/batch", json={"items": [FOLLOWING, EMPTY]})
            for answer, body in zip(batch.json()["items"], [FOLLOWING, EMPTY], strict=True):
                assert answer["source"] == "claude"
                check(answer, body)
            swap = {"chain": ["cache", "openai", "heuristic"]}
            assert (await http.put("/backend", json=swap, headers=ADMIN)).status_code == 200
            answer = (await http.post("/recommend", json=FOLLOWING)).json()
            assert (answer["source"], answer["label"]) == ("openai", "IDLE")
            check(answer, FOLLOWING)
            cached = (await http.post("/recommend", json=FOLLOWING)).json()
            assert cached["source"] == "cache"
            check(cached, FOLLOWING)


async def test_fallback_and_deferred_answers_carry_it(tmp_path) -> None:
    with FakeAnthropic(answer=DECIDE, faults=["500"] * 10, retry_after=0.0) as fake:
        async with llm_app(tmp_path, **claude_settings(fake), llm_retries=0) as (http, _app):
            answer = (await http.post("/recommend", json=CRITICAL)).json()
    assert (answer["source"], answer["fallback"]) == ("heuristic", True)
    check(answer, CRITICAL)

    with FakeAnthropic(answer=DECIDE, latency=0.05) as fake:
        settings = claude_settings(fake, chain_mode="async")
        async with llm_app(tmp_path / "async", **settings) as (http, app):
            answer = (await http.post("/recommend", json=FOLLOWING)).json()
            assert (answer["source"], answer["deferred"]) == ("heuristic", True)
            check(answer, FOLLOWING)
            batch = await http.post("/recommend/batch", json={"items": [CRITICAL, EMPTY]})
            for answer, body in zip(batch.json()["items"], [CRITICAL, EMPTY], strict=True):
                assert answer["deferred"] is True
                check(answer, body)
            assert await app.state.chain.queue.drained(timeout=20)
            # The teacher's own answer, from the cache, gets the same analysis.
            answer = (await http.post("/recommend", json=FOLLOWING)).json()
    assert (answer["source"], answer["deferred"]) == ("cache", False)
    check(answer, FOLLOWING)


class FakeSurrogate(Link):
    """A surrogate link that is sure of its answers, or only tentative."""

    name = "surrogate"

    def __init__(self, sure: bool) -> None:
        self.sure = sure

    def status(self) -> LinkStatus:
        return LinkStatus(available=True, detail="fake")

    async def answer(self, query: Query) -> Answer | Pass:
        guess = Answer(action=Action.FASTER, confidence=0.95 if self.sure else 0.4, margin=0.5)
        return guess if self.sure else Pass(reason="low confidence", tentative=guess)


@pytest.mark.parametrize("sure", [True, False])
async def test_surrogate_answers_carry_it(tmp_path, sure) -> None:
    # A tentative guess answers (fallback) when every later link passes: the cache misses.
    chain, _cache = make_chain(tmp_path, ["surrogate", "cache"], surrogate=FakeSurrogate(sure))
    bodies = [CRITICAL, FOLLOWING, EMPTY]
    answers = await chain.recommend_many([Observation(**b) for b in bodies])
    for answer, body in zip(answers, bodies, strict=True):
        assert (answer.source, answer.label, answer.fallback) == ("surrogate", "FASTER", not sure)
        assert answer.unsafe == expected(body)
        check(answer.model_dump(), body)
