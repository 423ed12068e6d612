"""Structured answers of the ``openai`` link (``ORACLE_LLM_STRUCTURED``), through the official
SDK over loopback HTTP to the wire-level fake OpenAI-compatible server: each mode's request
field, its answer read, the ``Final decision:`` fallback, the cache key, the ledger, and a
server that refuses the mode.

The app runs in-process on the test's event loop; the fake runs on loopback in its own thread.
"""

from __future__ import annotations

import logging
from typing import Any

import pytest
from pydantic import ValidationError

from fakes import FakeOpenAI
from oracle_service.budget import Usage
from oracle_service.budget.pricing import parse_prices, price_for
from oracle_service.contract.schemas import ACTION_NAMES
from oracle_service.distill import DistillationLog
from oracle_service.settings import Settings
from tests.conftest import highway_obs
from tests.helpers.app import async_app

pytestmark = pytest.mark.anyio

MODEL = "smol"
PRICES = {MODEL: {"input": 3.0, "output": 15.0}}  # [USD per million tokens]: a ledger of non-zeros
REASONED = "The leader is slower and 30 m ahead.\nFinal decision: SLOWER"
ENUM = list(ACTION_NAMES)


def openai_settings(fake: FakeOpenAI, mode: str | None, **more: Any) -> dict[str, Any]:
    settings: dict[str, Any] = {
        "chain": "cache,openai,heuristic",
        "openai_base_url": fake.base_url,
        "openai_api_key": "sk-local",
        "openai_model": MODEL,
        "prices": PRICES,
        "llm_retries": 0,
        **more,
    }
    if mode is not None:
        settings["llm_structured"] = mode
    return settings


def constraint_fields(request: dict[str, Any]) -> dict[str, Any]:
    return {k: request[k] for k in ("response_format", "grammar") if k in request}


def fake_cost(fake: FakeOpenAI) -> float:
    usage = Usage(fake.usage["prompt_tokens"], fake.usage["completion_tokens"])
    return price_for(MODEL, parse_prices(PRICES)).cost(usage)


def schema_of(fields: dict[str, Any]) -> dict[str, Any]:
    fmt = fields["response_format"]
    return fmt["json_schema"]["schema"] if fmt["type"] == "json_schema" else fmt["schema"]


async def test_each_mode_sends_its_field_and_reads_the_structured_answer(tmp_path):
    sent: dict[str, dict[str, Any]] = {}
    messages: dict[str, Any] = {}
    for mode in ("off", "json_schema", "json_object", "grammar"):
        with FakeOpenAI(answer=REASONED) as fake:
            settings = openai_settings(fake, mode)
            async with async_app(tmp_path / mode, **settings) as (http, _app):
                rec = (await http.post("/recommend", json=highway_obs())).json()
                budget = (await http.get("/budget")).json()
        assert fake.calls == 1, mode  # no reminder turn: the first answer was read
        assert (rec["source"], rec["label"], rec["fallback"]) == ("openai", "SLOWER", False)
        (request,) = fake.requests
        sent[mode], messages[mode] = constraint_fields(request), request["messages"]
        # The price and the ledger: the server's usage, priced as before.
        assert budget["calls"] == 1 and budget["spent_usd"] > 0
        assert budget["spent_usd"] == pytest.approx(fake_cost(fake), abs=1e-12)
        assert budget["tokens"]["input"] == fake.usage["prompt_tokens"]
        assert budget["tokens"]["output"] == fake.usage["completion_tokens"]
        (record,) = DistillationLog(tmp_path / mode / "cache")
        assert record.label == "SLOWER"
        assert record.model == (f"openai:{MODEL}" if mode == "off" else f"openai:{MODEL}+{mode}")
        if mode == "off":
            assert rec["rationale"] == "The leader is slower and 30 m ahead."
        else:
            assert rec["rationale"] is None  # a structured answer carries no reasoning
            assert record.usage.output_tokens == fake.usage["completion_tokens"] > 0
    assert sent["off"] == {}
    assert sent["json_schema"]["response_format"]["type"] == "json_schema"
    assert sent["json_schema"]["response_format"]["json_schema"]["strict"] is True
    assert sent["json_object"]["response_format"]["type"] == "json_object"
    for mode in ("json_schema", "json_object"):
        schema = schema_of(sent[mode])
        assert schema["properties"]["action"]["enum"] == ENUM and schema["required"] == ["action"]
    grammar = sent["grammar"]["grammar"]
    assert set(sent["grammar"]) == {"grammar"} and grammar.startswith("root ::=")
    assert all(f'"\\"{name}\\""' in grammar for name in ENUM)
    # The prompt itself is the same in every mode.
    assert all(m == messages["off"] for m in messages.values())


async def test_the_structured_answer_is_what_is_read(tmp_path):
    # The server is held to the enum and answers {"action": "LANE_LEFT"}; the free text
    # behind it would have been unparsable.
    with FakeOpenAI(answer="I would go LANE_LEFT here, I think.") as fake:
        async with async_app(tmp_path, **openai_settings(fake, "json_object")) as (http, _app):
            rec = (await http.post("/recommend", json=highway_obs())).json()
    assert (rec["source"], rec["label"], rec["fallback"]) == ("openai", "LANE_LEFT", False)
    assert fake.calls == 1


async def test_a_free_answer_falls_back_to_its_final_decision_line(tmp_path):
    # A server that takes the field but does not constrain its answer: the prompt's own
    # decision line is read, the invalid JSON before it does not count.
    answer = '{"action": "BRAKE"}\nThe leader is slower.\nFinal decision: SLOWER'
    with FakeOpenAI(answer=answer, constrain=False) as fake:
        async with async_app(tmp_path, **openai_settings(fake, "json_schema")) as (http, _app):
            rec = (await http.post("/recommend", json=highway_obs())).json()
    assert (rec["source"], rec["label"], rec["fallback"]) == ("openai", "SLOWER", False)
    assert fake.calls == 1 and "response_format" in fake.requests[0]
    assert rec["rationale"] == '{"action": "BRAKE"}\nThe leader is slower.'


async def test_a_malformed_structured_answer_is_asked_once_more_then_passes(tmp_path):
    with FakeOpenAI(answer=REASONED, faults=["garbage", "ok"]) as fake:
        async with async_app(tmp_path, **openai_settings(fake, "grammar")) as (http, _app):
            rec = (await http.post("/recommend", json=highway_obs())).json()
    assert (rec["source"], rec["label"]) == ("openai", "SLOWER")
    assert fake.calls == 2
    retry = fake.requests[1]
    assert [m["role"] for m in retry["messages"]] == ["system", "user", "assistant", "user"]
    assert "grammar" in retry  # the reminder turn is constrained too

    with FakeOpenAI(answer=REASONED, faults=["garbage", "garbage"]) as fake:
        async with async_app(tmp_path / "b", **openai_settings(fake, "grammar")) as (http, _app):
            rec = (await http.post("/recommend", json=highway_obs())).json()
    assert (rec["source"], rec["fallback"], fake.calls) == ("heuristic", True, 2)


async def test_llama_cpp_python_refuses_json_schema_and_the_chain_falls_back(tmp_path, caplog):
    caplog.set_level(logging.WARNING, logger="oracle_service.links.openai_compat")
    with FakeOpenAI(answer=REASONED, server="llama-cpp-python") as fake:
        settings = openai_settings(fake, "json_schema", llm_retries=1)
        async with async_app(tmp_path, **settings) as (http, _app):
            response = await http.post("/recommend", json=highway_obs())
            budget = (await http.get("/budget")).json()
    assert response.status_code == 200
    rec = response.json()
    assert (rec["source"], rec["fallback"]) == ("heuristic", True)
    assert fake.calls == 2 and fake.outcomes == ["500", "500"]  # a 5xx is retried, then passed
    assert budget["calls"] == 2 and budget["spent_usd"] == 0  # errors are not billed
    refusals = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert len(refusals) == 1 and "ORACLE_LLM_STRUCTURED=json_schema" in refusals[0]

    # The form that server takes answers.
    with FakeOpenAI(answer=REASONED, server="llama-cpp-python") as fake:
        async with async_app(tmp_path / "b", **openai_settings(fake, "json_object")) as (http, _):
            rec = (await http.post("/recommend", json=highway_obs())).json()
    assert (rec["source"], rec["label"], rec["fallback"]) == ("openai", "SLOWER", False)


async def test_the_mode_enters_the_cache_key_and_off_keeps_the_old_one(tmp_path):
    body = highway_obs()
    with FakeOpenAI(answer=REASONED) as fake:
        ids: dict[str, str] = {}
        for mode in (None, "off", "json_schema", "json_schema", "grammar"):
            async with async_app(tmp_path, **openai_settings(fake, mode)) as (http, _app):
                prompt = (await http.post("/prompt", json=body)).json()
                rec = (await http.post("/recommend", json=body)).json()
            key = mode or "default"
            suffix = "" if mode in (None, "off") else f"+{mode}"
            assert prompt["model"] == f"openai:{MODEL}{suffix}"
            assert rec["prompt_id"] == prompt["prompt_id"]
            if key in ids:  # the same mode after a restart: its own answer, from the cache
                assert rec["source"] == "cache" and rec["prompt_id"] == ids[key]
            ids[key] = rec["prompt_id"]
    # off (the default) keeps today's key; each structured mode has its own.
    assert ids["default"] == ids["off"]
    assert len({ids["off"], ids["json_schema"], ids["grammar"]}) == 3
    assert fake.calls == 3  # off once (default, then cached), json_schema once, grammar once


def test_an_unknown_mode_is_refused_by_name(monkeypatch):
    monkeypatch.setenv("ORACLE_LLM_STRUCTURED", "json")
    with pytest.raises(ValidationError, match="llm_structured"):
        Settings()
