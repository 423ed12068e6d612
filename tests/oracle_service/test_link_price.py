"""``GET /backend`` shows each LLM link's price: what its budget is charged per million tokens
(the wire contract a trainer prices prompts with, instead of importing the price table)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fakes import FakeAnthropic
from oracle_service.contract.schemas import BackendState
from tests.helpers.app import async_app

BODY = {"env": "highway", "kinematics": [[1, 100, 4, 25, 0], [1, 20, 0, -3, 0]]}


@pytest.mark.anyio
async def test_each_llm_link_has_its_models_price_and_the_others_none(tmp_path: Path) -> None:
    async with async_app(
        tmp_path,
        claude_model="claude-haiku-4-5-x",
        openai_model="llama-hosted",
        prices={"llama": {"input": 0.5, "output": 2.0}},
    ) as (http, _app):
        state = (await http.get("/backend")).json()
    BackendState.model_validate(state)
    links = state["links"]
    # the table's longest prefix (claude-haiku), with its own cache prices
    assert links["claude"]["price"] == {
        "model": "claude-haiku-4-5-x",
        "input": 1.0,
        "output": 5.0,
        "cache_write": 1.25,
        "cache_read": 0.1,
    }
    # ORACLE_PRICES without cache prices: written at 1.25x input, read at 0.1x, as charged
    assert links["openai"]["price"] == pytest.approx(
        {"model": "llama-hosted", "input": 0.5, "output": 2.0, "cache_write": 0.625,
         "cache_read": 0.05}
    )  # fmt: skip
    assert [n for n, link in links.items() if link["price"] is None] == [
        "cache",
        "surrogate",
        "heuristic",
    ]


@pytest.mark.anyio
async def test_the_price_shown_is_the_one_the_budget_is_charged(tmp_path: Path) -> None:
    with FakeAnthropic() as fake:
        async with async_app(
            tmp_path,
            chain="claude,heuristic",
            anthropic_api_key="sk-test",
            anthropic_base_url=fake.url,
            claude_model="claude-test-1",
            prices=json.loads('{"claude-test": {"input": 7.0, "output": 11.0, "cache_read": 0.2}}'),
        ) as (http, _app):
            price = (await http.get("/backend")).json()["links"]["claude"]["price"]
            answer = (await http.post("/recommend", json=BODY)).json()
            budget = (await http.get("/budget")).json()
    assert answer["source"] == "claude"
    assert price == {"model": "claude-test-1", "input": 7.0, "output": 11.0,
                     "cache_write": 8.75, "cache_read": 0.2}  # fmt: skip
    tokens = budget["tokens"]
    charged = sum(tokens[kind] * price[kind] for kind in tokens) / 1e6
    assert budget["spent_usd"] == pytest.approx(charged) and charged > 0
