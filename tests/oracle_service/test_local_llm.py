"""The ``openai`` link against a real language model (issue 30): llama-cpp-python's
OpenAI-compatible server on the shipped SmolLM2-135M weights (:mod:`fakes.local_llm`), one for
the module (the ``local_llm`` fixture), through the official SDK over loopback HTTP.

Free and structured answers, a label job, the asynchronous teacher, the ledger exact with
prices set, and the failure modes: the server killed mid-call, an answer it cannot complete,
a timeout, a mode it refuses (``json_schema``: a 500). Each ends as documented in
docs/guides/llm.md. What a local server cannot do (429s, usage fields of its own, price tables)
stays with the wire-level fakes (test_structured.py, test_llm.py).

SmolLM2-135M is a weak driver that reads the prompt; the tests check the wire, the link and the
ledger, never whether its decisions are good. The app runs in-process on the test's event loop;
every test asks few calls (the server answers a structured call in 0.1-0.5 s once the prompt's
static part is cached, and evaluates a new prompt in about a second).
"""

from __future__ import annotations

import asyncio
import copy
import time
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from starlette.requests import Request
from starlette.responses import JSONResponse

from fakes.local_llm import LocalLLM
from fakes.loopback import LoopbackServer
from oracle_service.contract.schemas import ACTION_NAMES, Observation
from oracle_service.distill import DistillationLog
from oracle_service.links.base import Query
from tests.conftest import distinct_observations, highway_obs
from tests.helpers.app import async_app
from tests.helpers.jobs import results_async, wait_done_async
from tests.helpers.servers import need_local_llm

# The module's server evaluates a new prompt in about 8 s of CPU on one thread, a known one's
# new part in under a second: minutes of wall time where the suite keeps the cores busy.
pytestmark = [
    pytest.mark.anyio,
    pytest.mark.slow,
    pytest.mark.xdist_group("local-llm"),
    pytest.mark.timeout(900),
]

RATES = {"input": 3.0, "output": 15.0}  # [USD per million tokens]: a ledger of non-zeros


def settings(llm: LocalLLM, mode: str, **more: Any) -> dict[str, Any]:
    """An app whose chain ``cache,openai,heuristic`` asks ``llm`` in ``mode``, priced."""
    return {
        "chain": "cache,openai,heuristic",
        "openai_base_url": llm.base_url,
        "openai_api_key": "not-needed",
        "openai_model": llm.model_name,
        "llm_structured": mode,
        "prices": {llm.model_name: RATES},
        "llm_retries": 0,
        "llm_timeout": 600.0,  # a new prompt on a busy machine: minutes (the default is 30 s)
        "admin_key": "adm",
        **more,
    }


def priced(input_tokens: int, output_tokens: int) -> float:
    return (input_tokens * RATES["input"] + output_tokens * RATES["output"]) / 1e6


def prompt_tokens(llm: LocalLLM, body: dict[str, Any]) -> int:
    """The server's own count of the prompt's tokens (its system and user messages, as the link
    sends them), asked directly: one token of answer."""
    prompt = Query.of(Observation.model_validate(body), "x").prompt
    messages = [
        {"role": "system", "content": prompt.system},
        {"role": "user", "content": prompt.user},
    ]
    reply = httpx.post(
        f"{llm.base_url}/chat/completions",
        json={"model": llm.model_name, "messages": messages, "max_tokens": 1, "temperature": 0},
        timeout=120,
    )
    assert reply.status_code == 200, reply.text
    return int(reply.json()["usage"]["prompt_tokens"])


@pytest.mark.parametrize("mode", ["json_object", "grammar"])
async def test_a_structured_answer_comes_from_the_model_and_the_ledger_is_exact(
    local_llm, tmp_path, mode
):
    """``json_object`` (a ``response_format`` with a schema) and ``grammar`` (a GBNF grammar in
    the request's ``grammar`` field) are both held by this server: the answer is the action's
    JSON, read as structured, billed at the server's own token counts."""
    body = highway_obs(last_action="IDLE")
    async with async_app(tmp_path, **settings(local_llm, mode)) as (http, _app):
        rec = (await http.post("/recommend", json=body)).json()
        again = (await http.post("/recommend", json=body)).json()
        budget = (await http.get("/budget")).json()
    assert (rec["source"], rec["fallback"]) == ("openai", False), rec
    assert rec["label"] in ACTION_NAMES
    assert (again["source"], again["label"]) == ("cache", rec["label"])  # asked once
    (record,) = DistillationLog(tmp_path / "cache")
    assert record.model == f"openai:{local_llm.model_name}+{mode}"
    assert record.label == rec["label"] and record.rationale is None
    # The ledger: one call, the server's own token counts, priced at ORACLE_PRICES' rates.
    usage = record.usage
    assert usage.input_tokens == prompt_tokens(local_llm, body) > 500  # the full prompt
    assert 0 < usage.output_tokens <= 32  # {"action": "<name>"}
    assert budget["calls"] == 1 and budget["reserved_usd"] == 0 and budget["uncertain_usd"] == 0
    assert budget["tokens"]["input"] == usage.input_tokens
    assert budget["tokens"]["output"] == usage.output_tokens
    cost = priced(usage.input_tokens, usage.output_tokens)
    assert budget["spent_usd"] == pytest.approx(cost, rel=1e-9) and cost > 0
    assert record.cost_usd == pytest.approx(cost, rel=1e-9)


async def test_a_free_answer_is_read_from_its_final_decision_line_or_falls_back(
    local_llm, tmp_path
):
    body = highway_obs(last_action="IDLE")
    more = {"llm_max_tokens": 48}  # what SmolLM2 writes free is rarely a decision: keep it short
    async with async_app(tmp_path, **settings(local_llm, "off", **more)) as (http, _app):
        rec = (await http.post("/recommend", json=body)).json()
        budget = (await http.get("/budget")).json()
    records = list(DistillationLog(tmp_path / "cache"))
    assert budget["calls"] in (1, 2) and budget["spent_usd"] > 0  # every call billed
    if rec["source"] == "openai":
        (record,) = records
        assert record.model == f"openai:{local_llm.model_name}" and record.label == rec["label"]
    else:  # no decision in either turn: the documented fallback, both turns billed
        assert (rec["source"], rec["fallback"]) == ("heuristic", True) and not records
        assert budget["calls"] == 2
    assert budget["tokens"]["output"] <= budget["calls"] * 48


async def test_json_schema_is_refused_by_this_server_and_the_chain_falls_back(
    local_llm, tmp_path, caplog
):
    """llama-cpp-python's server answers ``response_format: json_schema`` with a 500: the link
    passes (no retry here: ``llm_retries=0``), errors unbilled, and says which setting to
    change."""
    body = highway_obs(last_action="FASTER")
    async with async_app(tmp_path, **settings(local_llm, "json_schema")) as (http, _app):
        rec = (await http.post("/recommend", json=body)).json()
        budget = (await http.get("/budget")).json()
    assert (rec["source"], rec["fallback"]) == ("heuristic", True)
    # One call asked and refused: counted, not billed, nothing left reserved.
    assert budget["calls"] == 1 and budget["spent_usd"] == 0 and budget["reserved_usd"] == 0
    assert budget["tokens"]["input"] == 0 and budget["uncertain_usd"] == 0
    assert "ORACLE_LLM_STRUCTURED=json_schema" in caplog.text and "HTTP 500" in caplog.text


async def test_a_label_job_is_answered_by_the_model(local_llm, tmp_path):
    items = distinct_observations(2)
    async with async_app(tmp_path, **settings(local_llm, "json_object")) as (http, _app):
        job = await http.post("/label", json={"items": items, "backend": "openai"})
        assert job.status_code == 202, job.text
        job_id = job.json()["job_id"]
        status = await wait_done_async(http, job_id, timeout=600)
        lines = await results_async(http, job_id)
        budget = (await http.get("/budget")).json()
    assert (status["state"], status["done"], status["failed"]) == ("done", 2, 0), status
    assert [line["index"] for line in lines] == [0, 1]
    assert {line["source"] for line in lines} == {"openai"}
    assert all(line["label"] in ACTION_NAMES for line in lines)
    records = list(DistillationLog(tmp_path / "cache"))
    assert len(records) == 2 and budget["calls"] == 2
    assert budget["spent_usd"] == pytest.approx(sum(r.cost_usd for r in records), rel=1e-9)


async def test_the_async_teacher_asks_the_model_off_the_request_path(local_llm, tmp_path):
    body = highway_obs(last_action="LANE_LEFT")
    options = settings(local_llm, "json_object", chain_mode="async")
    async with async_app(tmp_path, **options) as (http, app):
        first = (await http.post("/recommend", json=body)).json()
        assert (first["source"], first["deferred"]) == ("heuristic", True)  # nothing waited
        assert await app.state.chain.queue.drained(timeout=600)
        second = (await http.post("/recommend", json=body)).json()
        queue = (await http.get("/budget")).json()["queue"]
    (record,) = DistillationLog(tmp_path / "cache")
    # The model's own answer, from the cache, for the prompt the stand-in answered.
    assert (second["source"], second["deferred"]) == ("cache", False)
    assert second["label"] == record.label and second["prompt_id"] == first["prompt_id"]
    assert queue["asked"] == 1 and queue["answered"] == 1 and queue["failed"] == {}


class CutAnswers(LoopbackServer):
    """A loopback proxy in front of the real server: each chat completion is passed on, and its
    answer's text comes back cut in half (``{"action": "SL``), as a connection or a token limit
    that stops a server mid-answer leaves it. What the server said is kept in :attr:`seen`."""

    provider = "cut-answers"

    def __init__(self, upstream: str) -> None:
        super().__init__()
        self.upstream = upstream
        self.seen: list[dict[str, Any]] = []  # the server's own replies, uncut

    def _build_app(self) -> FastAPI:
        app = FastAPI(lifespan=self._lifespan)

        @app.post("/v1/chat/completions")
        async def chat(request: Request) -> JSONResponse:
            async with httpx.AsyncClient(timeout=120) as client:
                reply = await client.post(
                    self.upstream + "/chat/completions",
                    content=await request.body(),
                    headers={"content-type": "application/json"},
                )
            body = reply.json()
            self.seen.append(copy.deepcopy(body))
            message = body["choices"][0]["message"]
            message["content"] = (message["content"] or "")[: len(message["content"] or "") // 2]
            return JSONResponse(body, status_code=reply.status_code)

        return app


async def test_a_malformed_answer_is_asked_again_then_falls_back(local_llm, tmp_path):
    """The model's structured answer, cut in half on its way back: neither a structured answer
    nor a decision line. The link asks once more with the reminder, then passes and the chain's
    next link answers; both calls were answered, so both are billed, at the server's counts."""
    body = highway_obs(last_action="SLOWER")
    with CutAnswers(local_llm.base_url) as proxy:
        options = settings(local_llm, "json_object", openai_base_url=proxy.url + "/v1")
        async with async_app(tmp_path, **options) as (http, _app):
            rec = (await http.post("/recommend", json=body)).json()
            budget = (await http.get("/budget")).json()
    assert (rec["source"], rec["fallback"]) == ("heuristic", True), rec
    assert len(proxy.seen) == 2  # the answer, then the answer to the reminder
    assert all(r["choices"][0]["message"]["content"].lstrip().startswith("{") for r in proxy.seen)
    used = [r["usage"] for r in proxy.seen]
    assert budget["calls"] == 2 and budget["uncertain_usd"] == 0
    assert budget["tokens"]["input"] == sum(u["prompt_tokens"] for u in used)
    assert budget["tokens"]["output"] == sum(u["completion_tokens"] for u in used)
    cost = sum(priced(u["prompt_tokens"], u["completion_tokens"]) for u in used)
    assert budget["spent_usd"] == pytest.approx(cost, rel=1e-9) and cost > 0
    assert not list(DistillationLog(tmp_path / "cache"))  # nothing was answered


async def test_a_timeout_falls_back_and_keeps_the_worst_case_as_uncertain(local_llm, tmp_path):
    body = highway_obs(last_action="LANE_RIGHT")  # a new end to a known prompt: little work
    more = {"llm_timeout": 0.01, "llm_max_tokens": 16}  # shorter than any answer of the model
    async with async_app(tmp_path, **settings(local_llm, "json_object", **more)) as (http, _app):
        rec = (await http.post("/recommend", json=body)).json()
        budget = (await http.get("/budget")).json()
    assert (rec["source"], rec["fallback"]) == ("heuristic", True)
    # Maybe billed: the call's worst case is kept as uncertain spend, and counts as a call.
    assert budget["uncertain_usd"] > 0 and budget["spent_usd"] == 0 and budget["calls"] == 1
    assert budget["reserved_usd"] == 0


async def test_the_server_killed_mid_call_ends_in_the_fallback(tmp_path):
    """SIGKILL while the server evaluates the prompt (its CPU time rising): the connection drops,
    the link passes, the chain's next link answers. A server of the test's own, not the
    module's."""
    victim = need_local_llm(tmp_path / "victim").start()
    try:
        body = highway_obs(ego_y=8.0, last_action="IDLE")
        options = settings(victim, "off", llm_max_tokens=300)
        async with async_app(tmp_path, **options) as (http, _app):
            idle = victim.cpu_seconds()
            call = asyncio.create_task(http.post("/recommend", json=body))
            deadline = time.monotonic() + 120
            while victim.cpu_seconds() < idle + 0.3:  # at work on this call
                assert not call.done(), (await call).json()
                assert time.monotonic() < deadline, victim.log()
                await asyncio.sleep(0.02)
            victim.kill()
            rec = (await call).json()
            budget = (await http.get("/budget")).json()
    finally:
        victim.stop()
    assert (rec["source"], rec["fallback"]) == ("heuristic", True), rec
    # A dropped connection is an error: counted as a call, not billed, nothing left reserved.
    assert budget["calls"] == 1 and budget["spent_usd"] == 0 and budget["reserved_usd"] == 0
    assert budget["uncertain_usd"] == 0
