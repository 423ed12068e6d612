"""trainer.study.cost: the tokens of the real Claude requests, their price as the oracle charges
it, and the counterfactual arithmetic. The cost module asks a real oracle over HTTP; the tests
check what it measures against the service's own code and a fake Anthropic server."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import pytest

from fakes import FakeAnthropic
from oracle_service.contract.schemas import ACTION_NAMES, BatchRequest, LinkPrice, Observation
from oracle_service.domain import heuristic
from oracle_service.domain.prompts import build_prompt, highway, roundabout
from oracle_service.domain.scene import analyse
from oracle_service.settings import Settings
from tests.helpers.app import async_app
from trainer.client import OracleClient
from trainer.envs import EnvConfig
from trainer.study.cost import (
    TOKEN_METHOD,
    Counterfactual,
    PromptTokens,
    TeacherModel,
    claude_price,
    count_tokens,
    counterfactual,
    describe,
    measure,
    sample_observations,
    teacher_oracle,
)

SAMPLES = 12  # a few highway-fast steps: enough to cross an episode's first step and later ones
# claude-sonnet: input 3, output 15, cache write 3.75, cache read 0.30 USD per Mtok.
SONNET = LinkPrice(model="claude-sonnet-5-5", input=3.0, output=15.0, cache_write=3.75,
                   cache_read=0.30)  # fmt: skip


@pytest.fixture(scope="module")
def client() -> Iterator[OracleClient]:
    with teacher_oracle(TeacherModel()) as client:
        yield client


@pytest.fixture(scope="module")
def bodies(client: OracleClient) -> list[dict]:
    return sample_observations(client, EnvConfig(), n=SAMPLES, seed=3)


def tokens(static: int, dynamic: float) -> PromptTokens:
    return PromptTokens(
        env="highway", static=static, dynamic_mean=dynamic, samples=1, prompt="full", method="t"
    )


# -- the prompts: what the claude link really sends ------------------------------------------------


def claude_oracle(tmp_path, fake):
    """The app in-process; no answer cache: every body is sent."""
    return async_app(
        tmp_path, chain="claude,heuristic", anthropic_api_key="sk-test", anthropic_base_url=fake.url
    )


@pytest.mark.slow  # the teacher's oracle: a process
@pytest.mark.anyio
@pytest.mark.parametrize("variant", ["full", "minimal"])
async def test_measured_parts_are_those_of_the_request_the_claude_link_sends(
    tmp_path, client, bodies, variant
):
    with FakeAnthropic() as fake:
        async with claude_oracle(tmp_path, fake) as (http, _app):
            for body in bodies[:4]:
                answer = await http.post("/recommend", json={**body, "prompt": variant})
                assert answer.json()["source"] == "claude"
        sent = fake.requests
    assert len(sent) == 4
    for body, request in zip(bodies[:4], sent, strict=True):
        (system,) = request["system"]
        assert system["cache_control"] == {"type": "ephemeral"}
        (message,) = request["messages"]
        measured = measure(client, [body], variant)
        assert measured.static == count_tokens(system["text"])
        assert measured.dynamic_mean == count_tokens(message["content"])
    assert measure(client, bodies[:4], variant).dynamic_mean == pytest.approx(
        sum(count_tokens(r["messages"][0]["content"]) for r in sent) / 4
    )


@pytest.mark.slow  # the teacher's oracle: a process
def test_static_part_is_the_env_and_variants_system_text(client, bodies):
    full = measure(client, bodies, "full")
    assert (full.env, full.prompt, full.samples, full.method) == (
        "highway",
        "full",
        SAMPLES,
        TOKEN_METHOD,
    )
    assert full.static == count_tokens(highway.SYSTEM_FULL)
    assert measure(client, bodies, "minimal").static == count_tokens(highway.SYSTEM_MINIMAL)
    assert measure(client, bodies, "minimal").static < full.static
    # no_verification keeps the system text and drops the attention points from each request
    no_verification = measure(client, bodies, "no_verification")
    assert no_verification.static == full.static
    assert no_verification.dynamic_mean < full.dynamic_mean
    users = [
        count_tokens(build_prompt(analyse(Observation.model_validate(b)), "full").user)
        for b in bodies
    ]
    assert full.dynamic_mean == pytest.approx(sum(users) / len(users))


@pytest.mark.slow  # the teacher's oracle: a process
def test_roundabout_has_its_own_static_part_and_envs_are_measured_apart(client, bodies):
    ring = sample_observations(client, EnvConfig(env="roundabout"), n=2, seed=0)
    assert measure(client, ring).env == "roundabout"
    assert measure(client, ring).static == count_tokens(roundabout.SYSTEM_FULL)
    with pytest.raises(ValueError, match="one env at a time"):
        measure(client, [*bodies[:2], *ring])
    with pytest.raises(ValueError, match="no observations"):
        measure(client, [])
    with pytest.raises(ValueError, match="unknown prompt variant"):
        measure(client, bodies, "short")


def test_count_tokens_is_characters_over_three_and_a_half():
    assert count_tokens("") == 0
    assert count_tokens("x" * 7) == 2
    assert count_tokens("x" * 8) == 3
    assert "3.5" in TOKEN_METHOD


# -- the observations ------------------------------------------------------------------------------


@pytest.mark.slow  # the teacher's oracle: a process
def test_sampled_bodies_are_driven_by_the_heuristic_as_the_trainer_sends_them(client, bodies):
    assert len(bodies) == SAMPLES
    observations = BatchRequest.model_validate({"items": bodies}).items
    assert {o.env for o in observations} == {"highway"}
    assert {o.prompt for o in observations} == {"full"}
    assert "last_action" not in bodies[0]  # an episode's first decision has none
    # every later one is the action the driver (the oracle's heuristic) took in the state before
    for before, after in itertools.pairwise(observations):
        if after.last_action is not None:
            taken = heuristic.decide(analyse(before)).action
            assert after.last_action == ACTION_NAMES[int(taken)]
    assert sum(o.last_action is not None for o in observations) >= SAMPLES - 2
    # no answer cache: a near-identical state (the same rounded prompt) is answered on its own
    assert client.backend()["chain"] == ["heuristic"]
    assert sample_observations(client, EnvConfig(), n=3, seed=3) == bodies[:3]  # seeded
    assert sample_observations(client, EnvConfig(), n=3, seed=4) != bodies[:3]
    with pytest.raises(ValueError, match="at least 1"):
        sample_observations(client, EnvConfig(), n=0)


# -- the price: the oracle's -----------------------------------------------------------------------


@pytest.mark.slow  # the teacher's oracle: a process
def test_the_price_is_the_oracles_for_the_teachers_model(client, monkeypatch):
    assert claude_price(client, "claude-sonnet-5-5") == SONNET
    with pytest.raises(ValueError, match=r"prices 'claude-sonnet-5-5', not 'claude-haiku-4-5'.*"
                       r"ORACLE_CLAUDE_MODEL=claude-haiku-4-5"):  # fmt: skip
        claude_price(client, "claude-haiku-4-5")
    # the teacher's oracle asks its model, priced by the longest prefix, ORACLE_PRICES first
    monkeypatch.setenv("ORACLE_PRICES", '{"claude-haiku-4-5-1": {"input": 2.0, "output": 4.0}}')
    for model, rates in (
        ("claude-haiku-4-5", (1.0, 5.0, 1.25, 0.10)),
        ("claude-haiku-4-5-1", (2.0, 4.0, 2.5, 0.2)),
        ("claude-next", (3.0, 15.0, 3.75, 0.30)),  # the claude link's default
    ):
        with teacher_oracle(TeacherModel(model=model)) as other:
            price = claude_price(other, model)
        got = (price.input, price.output, price.cache_write, price.cache_read)
        assert got == pytest.approx(rates), model


# -- the counterfactual ----------------------------------------------------------------------------


def test_counterfactual_by_hand_with_a_cached_static_part():
    teacher = TeacherModel(model="claude-sonnet-5-5", latency_s=2.0, concurrency=4, max_tokens=300)
    got = counterfactual(100, tokens(static=2000, dynamic=500.0), SONNET, teacher)
    # The first 4 concurrent requests write the 2000 static tokens, the other 96 read them.
    usd = (100 * 500 * 3.0 + 100 * 300 * 15.0 + 4 * 2000 * 3.75 + 96 * 2000 * 0.30) / 1e6
    assert got == Counterfactual(
        calls=100,
        time_s=100 * 2.0 / 4,
        cost_usd=pytest.approx(usd),
        input_tokens=50_000.0,
        cache_read_tokens=192_000.0,
        output_tokens=30_000.0,
        cache_writes=4,
        cached=True,
    )
    assert usd == pytest.approx(0.6876)


def test_a_static_part_below_the_cache_floor_is_billed_as_input():
    teacher = TeacherModel(latency_s=1.5, concurrency=1, max_tokens=300)
    got = counterfactual(100, tokens(static=360, dynamic=500.0), SONNET, teacher)
    assert not got.cached and got.cache_writes == 0 and got.cache_read_tokens == 0.0
    assert got.input_tokens == 100 * (360 + 500)
    assert got.cost_usd == pytest.approx((86_000 * 3.0 + 30_000 * 15.0) / 1e6)
    assert got.time_s == pytest.approx(150.0)
    # a lower floor caches the same prompt
    low_floor = TeacherModel(concurrency=1, min_cache_tokens=256)
    low = counterfactual(100, tokens(360, 500.0), SONNET, low_floor)
    assert low.cached and low.cache_writes == 1 and low.cost_usd < got.cost_usd


def test_no_calls_cost_nothing_and_take_no_time():
    got = counterfactual(0, tokens(2000, 500.0), SONNET)
    assert (got.calls, got.time_s, got.cost_usd, got.cache_writes) == (0, 0.0, 0.0, 0)
    assert got.input_tokens == got.cache_read_tokens == got.output_tokens == 0.0
    with pytest.raises(ValueError, match="calls must be >= 0"):
        counterfactual(-1, tokens(2000, 500.0), SONNET)


def test_another_price_costs_the_same_tokens_at_its_rates():
    haiku = LinkPrice(model="claude-haiku-4-5", input=1.0, output=5.0, cache_write=1.25,
                      cache_read=0.1)  # fmt: skip
    teacher = TeacherModel(model="claude-haiku-4-5", concurrency=1, max_tokens=100)
    got = counterfactual(10, tokens(360, 140.0), haiku, teacher)
    assert got.cost_usd == pytest.approx((10 * 500 * 1.0 + 10 * 100 * 5.0) / 1e6)


def test_teacher_defaults_are_the_oracles(monkeypatch):
    for name in ("ORACLE_CLAUDE_MODEL", "ORACLE_LLM_CONCURRENCY", "ORACLE_LLM_MAX_TOKENS"):
        monkeypatch.delenv(name, raising=False)
    settings = Settings()
    teacher = TeacherModel()
    assert (teacher.model, teacher.concurrency, teacher.max_tokens) == (
        settings.claude_model,
        settings.llm_concurrency,
        settings.llm_max_tokens,
    )
    assert TeacherModel.for_envs(1).concurrency == 1
    assert TeacherModel.for_envs(64).concurrency == settings.llm_concurrency
    assert TeacherModel.for_envs(64, concurrency=16, latency_s=3.0).concurrency == 16
    for bad in ({"latency_s": -1.0}, {"latency_s": math.nan}, {"concurrency": 0}):
        with pytest.raises(ValueError):
            TeacherModel(**bad)


@pytest.mark.slow  # the teacher's oracle: a process
def test_method_states_tokens_prices_latency_and_the_output_bound(client, bodies):
    text = describe(claude_price(client, TeacherModel().model))
    for part in (TOKEN_METHOD, "$3.00", "$3.75", "$0.30", "$15.00", "max_tokens = 300", "1.5 s",
                 "claude-sonnet-5-5", "GET /backend", "POST /prompt"):  # fmt: skip
        assert part in text
    text = describe(SONNET, TeacherModel.for_envs(1), tokens=[measure(client, bodies)])
    assert "1 call(s) in flight" in text
    assert f"{count_tokens(highway.SYSTEM_FULL)} static tokens (too short for the cache" in text
    haiku = LinkPrice(model="claude-haiku-4-5", input=1.0, output=5.0, cache_write=1.25,
                      cache_read=0.1)  # fmt: skip
    assert "$1.00" in describe(haiku) and "to claude-haiku-4-5 (" in describe(haiku)
