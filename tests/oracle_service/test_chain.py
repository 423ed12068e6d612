"""The answer chain and the cache link, without HTTP."""

from __future__ import annotations

import asyncio

import pytest

from oracle_service.cache import AnswerCache
from oracle_service.contract.schemas import Action, LinkStatus, Observation
from oracle_service.domain.chain import AnswerChain, ChainConfig
from oracle_service.domain.prompts import build_prompt, prompt_id
from oracle_service.domain.scene import analyse
from oracle_service.errors import BackendUnavailable, ConfigError
from oracle_service.http.composition import build_links
from oracle_service.links import heuristic as heuristic_link
from oracle_service.links.base import Answer, Link, Pass, Query
from oracle_service.metrics import Metrics
from oracle_service.settings import Settings
from tests.conftest import distinct_observations


class SlowTeacher(Link):
    """A teacher link that takes its time and then either answers or fails."""

    name = "claude"
    teacher = True

    def __init__(self, delay: float, answer: Action | None, model: str = "fake-llm") -> None:
        self.delay = delay
        self.reply = answer
        self._model = model
        self.calls = 0

    @property
    def model(self) -> str:
        return self._model

    def status(self) -> LinkStatus:
        return LinkStatus(available=True, detail="fake")

    async def answer(self, query: Query) -> Answer | Pass:
        self.calls += 1
        await asyncio.sleep(self.delay)
        if self.reply is None:
            return Pass(reason="error", failed=True)
        return Answer(action=self.reply, rationale="fake says so")


def make_chain(tmp_path, chain, **links):
    cache = AnswerCache(tmp_path / "cache")
    all_links = build_links(Settings(cache_dir=tmp_path / "cache"), cache)
    all_links.update(links)
    return AnswerChain(all_links, ChainConfig(tuple(chain)), Metrics(), cache=cache), cache


def obs(i=0):
    return Observation(**distinct_observations(i + 1)[i])


def test_teacher_answers_are_cached_under_their_own_model(tmp_path):
    llm = SlowTeacher(0.0, Action.LANE_LEFT)
    chain, _cache = make_chain(tmp_path, ["cache", "claude", "heuristic"], claude=llm)
    o = obs()
    first = asyncio.run(chain.recommend(o))
    assert (first.source, first.label, first.fallback) == ("claude", "LANE_LEFT", False)
    prompt = build_prompt(analyse(o), o.prompt)
    assert first.prompt_id == prompt_id("fake-llm", prompt)
    second = asyncio.run(chain.recommend(o))
    assert (second.source, second.label) == ("cache", "LANE_LEFT")
    assert llm.calls == 1


def test_a_fallback_answer_is_not_served_as_the_teachers(tmp_path):
    failing = SlowTeacher(0.0, None)
    chain, cache = make_chain(tmp_path, ["cache", "claude", "heuristic"], claude=failing)
    o = obs()
    first = asyncio.run(chain.recommend(o))
    assert first.source == "heuristic" and first.fallback is True
    # The heuristic's answer went in under the heuristic's key, not the LLM's ...
    prompt = build_prompt(analyse(o), o.prompt)
    assert cache.cached(prompt_id(heuristic_link.MODEL, prompt)) is not None
    assert cache.cached(prompt_id("fake-llm", prompt)) is None
    # ... so the next request asks the LLM again instead of replaying the fallback.
    asyncio.run(chain.recommend(o))
    assert failing.calls == 2


def test_a_request_keeps_the_chain_it_started_with(tmp_path):
    slow = SlowTeacher(0.2, None)  # passes after 0.2 s
    chain, _ = make_chain(tmp_path, ["claude", "heuristic"], claude=slow)

    async def scenario():
        in_flight = asyncio.create_task(chain.recommend(obs(0)))
        await asyncio.sleep(0.05)  # the request is inside the slow link now
        chain.swap(ChainConfig(("cache",)))
        answered = await in_flight
        with pytest.raises(BackendUnavailable, match="cache: miss"):
            await chain.recommend(obs(1))  # a new request sees only the new chain
        return answered

    answered = asyncio.run(scenario())
    assert answered.source == "heuristic" and answered.fallback is True


def test_a_link_that_raises_falls_through(tmp_path):
    class Broken(SlowTeacher):
        async def answer(self, query):
            raise RuntimeError("kaboom")

    chain, _ = make_chain(tmp_path, ["claude", "heuristic"], claude=Broken(0, None))
    rec = asyncio.run(chain.recommend(obs()))
    assert rec.source == "heuristic" and rec.fallback is True


def test_a_link_whose_batch_call_raises_falls_through_for_every_item(tmp_path):
    class BrokenBatch(SlowTeacher):
        async def answer_many(self, queries):
            raise RuntimeError("kaboom")

    llm = BrokenBatch(0, Action.FASTER)
    chain, _ = make_chain(tmp_path, ["claude", "heuristic"], claude=llm)
    recs = asyncio.run(chain.recommend_many([obs(0), obs(1)]))
    assert [(r.source, r.fallback) for r in recs] == [("heuristic", True)] * 2
    # One item takes the link's plain call, which works here.
    (alone,) = asyncio.run(chain.recommend_many([obs(2)]))
    assert (alone.source, alone.label, alone.fallback) == ("claude", "FASTER", False)


def test_one_walk_for_one_item_and_a_batch(tmp_path):
    """A batch answers each item as it is answered alone, with the chain it is given, and an
    item no link answers is a 503 naming why each link passed."""
    chain, _ = make_chain(tmp_path, ["cache", "heuristic"])
    items = [obs(i) for i in range(3)]
    alone = [asyncio.run(chain.recommend(o)) for o in items]  # fills the cache
    together = asyncio.run(chain.recommend_many(items))
    assert [r.label for r in together] == [r.label for r in alone]
    assert {r.source for r in together} == {"cache"}
    direct = asyncio.run(chain.recommend_many(items, ChainConfig(("heuristic",))))
    assert [(r.source, r.label) for r in direct] == [("heuristic", r.label) for r in alone]
    with pytest.raises(BackendUnavailable, match="cache: miss"):
        asyncio.run(chain.recommend_many([obs(3), *items], ChainConfig(("cache",))))
    assert asyncio.run(chain.recommend_many([])) == []


@pytest.mark.parametrize(
    ("chain", "message"),
    [((), "empty"), (("cache", "gpt"), "unknown link"), (("cache", "cache"), "twice")],
)
def test_bad_chain_configs(chain, message):
    with pytest.raises(ConfigError, match=message):
        ChainConfig(chain)


def test_cache_persists_and_ignores_malformed_entries(tmp_path):
    async def body() -> None:
        store = AnswerCache(tmp_path / "c", memory_entries=2)
        store.set("a", Answer(action=Action.FASTER, rationale="r", source="heuristic", model="m"))
        await store.aclose()
        import diskcache

        with diskcache.Cache(str(tmp_path / "c")) as disk:
            disk.set("bad", {"action": 99})
        reopened = AnswerCache(tmp_path / "c", memory_entries=2)
        got, bad, missing = await reopened.aget_many(["a", "bad", "missing"])
        assert got is not None and (got.action, got.rationale, got.source, got.model) == (
            Action.FASTER,
            "r",
            "heuristic",
            "m",
        )
        assert bad is None and missing is None
        reopened.count_soon()
        await asyncio.sleep(0.05)
        assert reopened.entries == 2
        await reopened.aclose()

    asyncio.run(body())


def test_memory_front_is_bounded(tmp_path):
    async def body() -> None:
        store = AnswerCache(tmp_path / "c", memory_entries=3)
        for i in range(10):
            store.set(f"k{i}", Answer(action=Action.IDLE))
        assert len(store._memory) == 3
        await store.flush()
        assert (await store.aget_many(["k0"]))[0] is not None  # still on disk
        await store.aclose()

    asyncio.run(body())
