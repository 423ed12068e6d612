"""The fake LLM servers, exercised through the real ``anthropic`` and ``openai`` SDKs."""

from __future__ import annotations

import asyncio
import re
import socket
import time
from typing import Any

import anthropic
import httpx
import openai
import pytest

from fakes import DEFAULT_ANSWER, GARBAGE_ANSWER, FakeAnthropic, FakeOpenAI
from tests.fakes import fixtures

fake_anthropic = fixtures.fake_anthropic
fake_openai = fixtures.fake_openai

MODEL = "claude-fake-1"
USER: Any = [{"role": "user", "content": "Ego speed 25 m/s, leader 12 m ahead."}]
SYSTEM_TEXT = "You are a careful highway driver. Answer with 'Final decision: <ACTION>'. " * 8
CACHED_SYSTEM = [{"type": "text", "text": SYSTEM_TEXT, "cache_control": {"type": "ephemeral"}}]


def anthropic_client(fake: FakeAnthropic, **kw: Any) -> anthropic.Anthropic:
    kw.setdefault("max_retries", 0)
    return anthropic.Anthropic(api_key="test", base_url=fake.url, **kw)


def ask_anthropic(client: anthropic.Anthropic, **kw: Any) -> anthropic.types.Message:
    kw.setdefault("max_tokens", 64)
    kw.setdefault("messages", USER)
    return client.messages.create(model=MODEL, **kw)


def openai_client(fake: FakeOpenAI, **kw: Any) -> openai.OpenAI:
    kw.setdefault("max_retries", 0)
    return openai.OpenAI(api_key="test", base_url=fake.base_url, **kw)


def ask_openai(client: openai.OpenAI, **kw: Any) -> Any:
    messages = [{"role": "system", "content": "Drive."}, *USER]
    return client.chat.completions.create(model="llama-fake", messages=messages, **kw)


def client_for(fake: FakeAnthropic | FakeOpenAI, **kw: Any) -> anthropic.Anthropic | openai.OpenAI:
    """The matching sync SDK client, without retries unless ``max_retries`` is given."""
    if isinstance(fake, FakeAnthropic):
        return anthropic_client(fake, **kw)
    return openai_client(fake, **kw)


def ask(
    fake: FakeAnthropic | FakeOpenAI,
    client: anthropic.Anthropic | openai.OpenAI | None = None,
    timeout: float | None = None,
) -> str:
    """The answer text through the matching sync SDK (a fresh client unless one is given)."""
    if client is None:
        client = client_for(fake, **({} if timeout is None else {"timeout": timeout}))
    if isinstance(client, anthropic.Anthropic):
        block = ask_anthropic(client).content[0]
        assert block.type == "text"
        return block.text
    return ask_openai(client).choices[0].message.content or ""


FAKES = [pytest.param(FakeAnthropic, id="anthropic"), pytest.param(FakeOpenAI, id="openai")]
TIMEOUT_ERRORS = {FakeAnthropic: anthropic.APITimeoutError, FakeOpenAI: openai.APITimeoutError}


# ---------------------------------------------------------------------------------- Anthropic


def test_anthropic_message_shape_and_usage() -> None:
    with FakeAnthropic() as fake:
        msg = ask_anthropic(anthropic_client(fake), system="Be brief.")
    assert msg.type == "message" and msg.role == "assistant" and msg.model == MODEL
    assert msg.id.startswith("msg_")
    assert [b.type for b in msg.content] == ["text"]
    assert msg.content[0].type == "text" and msg.content[0].text == DEFAULT_ANSWER
    assert msg.stop_reason == "end_turn" and msg.stop_sequence is None
    expected_in = -(-len("Be brief.") // 4) + -(-len(USER[0]["content"]) // 4)
    assert msg.usage.input_tokens == expected_in
    assert msg.usage.output_tokens == -(-len(DEFAULT_ANSWER) // 4)
    assert msg.usage.cache_creation_input_tokens == msg.usage.cache_read_input_tokens == 0
    assert fake.calls == fake.ok_calls == 1
    assert fake.requests[0]["system"] == "Be brief." and fake.requests[0]["max_tokens"] == 64
    assert fake.usage["input_tokens"] == expected_in


def test_anthropic_prompt_cache_written_then_read() -> None:
    with FakeAnthropic() as fake:
        client = anthropic_client(fake)
        first = ask_anthropic(client, system=CACHED_SYSTEM)
        second = ask_anthropic(client, system=CACHED_SYSTEM)
        uncached = ask_anthropic(client, system=SYSTEM_TEXT)
        totals = fake.usage
    system_tokens = -(-len(SYSTEM_TEXT) // 4)
    assert first.usage.cache_creation_input_tokens == system_tokens
    assert first.usage.cache_read_input_tokens == 0
    assert second.usage.cache_creation_input_tokens == 0
    assert second.usage.cache_read_input_tokens == system_tokens
    # The cached prefix is not billed again as plain input.
    assert first.usage.input_tokens == second.usage.input_tokens
    assert uncached.usage.input_tokens == first.usage.input_tokens + system_tokens
    assert totals["cache_creation_input_tokens"] == totals["cache_read_input_tokens"]
    assert totals["cache_read_input_tokens"] == system_tokens


def test_anthropic_answer_function_sees_system_and_last_user_text() -> None:
    seen: list[tuple[str, str]] = []

    def answer(system_text: str, user_text: str) -> str:
        seen.append((system_text, user_text))
        action = "SLOWER" if "12 m" in user_text else "FASTER"
        return f"Reasoning...\nFinal decision: {action}"

    with FakeAnthropic(answer=answer) as fake:
        msg = ask_anthropic(anthropic_client(fake), system=CACHED_SYSTEM)
    assert msg.content[0].type == "text"
    assert msg.content[0].text.endswith("Final decision: SLOWER")
    assert seen == [(SYSTEM_TEXT, USER[0]["content"])]


def test_anthropic_answer_cut_at_max_tokens_and_stop_sequence() -> None:
    with FakeAnthropic(answer="one two three four five") as fake:
        client = anthropic_client(fake)
        cut = ask_anthropic(client, max_tokens=2)
        stopped = ask_anthropic(client, stop_sequences=["four"])
    assert cut.stop_reason == "max_tokens" and cut.usage.output_tokens == 2
    assert cut.content[0].type == "text" and cut.content[0].text == "one two "
    assert stopped.stop_reason == "stop_sequence" and stopped.stop_sequence == "four"


@pytest.mark.serial
def test_anthropic_429_retried_by_sdk_using_retry_after() -> None:
    with FakeAnthropic(faults=["429", "429"], retry_after=0.01) as fake:
        start = time.monotonic()
        msg = ask_anthropic(anthropic_client(fake, max_retries=2))
        elapsed = time.monotonic() - start
        assert fake.calls == 3 and fake.ok_calls == 1
        assert fake.outcomes == ["429", "429", "ok"]
    assert msg.content[0].type == "text" and msg.content[0].text == DEFAULT_ANSWER
    # Exponential backoff would wait >= 0.375 s + 0.75 s; a 10 ms retry-after is honoured.
    assert elapsed < 1.0


@pytest.mark.parametrize(
    ("fault", "error_class", "error_type"),
    [
        ("429", anthropic.RateLimitError, "rate_limit_error"),
        ("529", anthropic.OverloadedError, "overloaded_error"),
        ("500", anthropic.InternalServerError, "api_error"),
        ("503", anthropic.ServiceUnavailableError, "api_error"),
    ],
)
def test_anthropic_status_faults_map_to_sdk_errors(
    fault: str, error_class: type[anthropic.APIStatusError], error_type: str
) -> None:
    with FakeAnthropic(faults=[fault], retry_after=3) as fake:
        with pytest.raises(error_class) as info:
            ask_anthropic(anthropic_client(fake))
        assert fake.calls == 1 and fake.ok_calls == 0 and fake.usage["output_tokens"] == 0
    err = info.value
    assert err.status_code == int(fault) and err.type == error_type
    assert isinstance(err.body, dict) and err.body["type"] == "error"
    if fault in ("429", "529", "503"):
        assert err.response.headers["retry-after"] == "3"
    if fault != "429":
        assert isinstance(err, anthropic.InternalServerError)


def test_anthropic_x_should_retry_false_stops_sdk_retries() -> None:
    with FakeAnthropic(faults=["529"], should_retry=False) as fake:
        with pytest.raises(anthropic.OverloadedError):
            ask_anthropic(anthropic_client(fake, max_retries=3))
        assert fake.calls == 1


def test_anthropic_auth_and_request_validation() -> None:
    with FakeAnthropic(api_key="right") as fake:
        with pytest.raises(anthropic.AuthenticationError) as info:
            ask_anthropic(anthropic_client(fake))
        assert info.value.type == "authentication_error"
        good = anthropic.Anthropic(api_key="right", base_url=fake.url, max_retries=0)
        with pytest.raises(anthropic.BadRequestError, match="messages"):
            ask_anthropic(good, messages=[])
        with pytest.raises(anthropic.BadRequestError, match="Extra inputs"):
            ask_anthropic(good, extra_body={"temprature": 0})
        # Raw HTTP: the header-based checks, and `x-api-key` (what older SDKs send).
        body = {"model": MODEL, "max_tokens": 8, "messages": USER}
        no_version = httpx.post(
            fake.url + "/v1/messages", json=body, headers={"x-api-key": "right"}
        )
        assert no_version.status_code == 400
        assert no_version.json()["error"]["type"] == "invalid_request_error"
        headers = {"x-api-key": "right", "anthropic-version": "2023-06-01"}
        ok = httpx.post(fake.url + "/v1/messages", json=body, headers=headers)
        assert ok.status_code == 200 and ok.headers["request-id"].startswith("req_")
        missing = httpx.post(fake.url + "/v1/messages", json=body)
        assert missing.status_code == 401
        assert missing.json()["error"]["type"] == "authentication_error"
        assert fake.outcomes == ["401", "400", "400", "400", "ok", "401"]


def test_anthropic_async_client_and_concurrency_counter() -> None:
    async def main(fake: FakeAnthropic, limit: int) -> list[str]:
        client = anthropic.AsyncAnthropic(api_key="test", base_url=fake.url, max_retries=0)
        gate = asyncio.Semaphore(limit)

        async def one() -> str:
            async with gate:
                msg = await client.messages.create(model=MODEL, max_tokens=32, messages=USER)
            block = msg.content[0]
            return block.text if block.type == "text" else ""

        try:
            return await asyncio.gather(*(one() for _ in range(6)))
        finally:
            await client.close()

    with FakeAnthropic(latency=0.2) as fake:
        assert asyncio.run(main(fake, limit=6)) == [DEFAULT_ANSWER] * 6
        assert fake.max_in_flight == 6  # latency overlaps: the server never blocks
        fake.reset()
        asyncio.run(main(fake, limit=2))
        assert fake.max_in_flight == 2 and fake.calls == 6 and fake.in_flight == 0


def test_anthropic_batches_round_trip_sync() -> None:
    params: Any = {"model": MODEL, "max_tokens": 32, "messages": USER, "system": CACHED_SYSTEM}
    with FakeAnthropic(batch_pending_polls=1, batch_faults=["ok", "529", "garbage"]) as fake:
        client = anthropic_client(fake)
        batch = client.messages.batches.create(
            requests=[{"custom_id": f"obs-{i}", "params": params} for i in range(3)]
        )
        assert batch.id.startswith("msgbatch_") and batch.processing_status == "in_progress"
        assert batch.request_counts.processing == 3 and batch.results_url is None
        assert client.messages.batches.retrieve(batch.id).processing_status == "in_progress"
        done = client.messages.batches.retrieve(batch.id)
        assert done.processing_status == "ended" and done.ended_at is not None
        assert (done.request_counts.succeeded, done.request_counts.errored) == (2, 1)
        assert done.results_url == f"{fake.url}/v1/messages/batches/{batch.id}/results"
        results = {r.custom_id: r.result for r in client.messages.batches.results(batch.id)}
        listed = client.messages.batches.list()
        assert [b.id for b in listed.data] == [batch.id]
        assert fake.calls == 0 and fake.batch_requests == 3 and fake.batches_created == 1
        usage, batch_usage = fake.usage, fake.batch_usage
    ok, errored, garbage = results["obs-0"], results["obs-1"], results["obs-2"]
    assert ok.type == "succeeded" and garbage.type == "succeeded"
    assert ok.message.content[0].type == "text" and ok.message.content[0].text == DEFAULT_ANSWER
    assert garbage.message.content[0].type == "text"
    assert garbage.message.content[0].text == GARBAGE_ANSWER
    assert ok.message.usage.service_tier == "batch"
    assert errored.type == "errored" and errored.error.error.type == "overloaded_error"
    # Batch items share the prompt cache: the first writes it, the second reads it.
    assert (ok.message.usage.cache_creation_input_tokens or 0) > 0
    assert (garbage.message.usage.cache_read_input_tokens or 0) > 0
    assert usage == batch_usage and usage["output_tokens"] > 0


def test_anthropic_batches_async_and_cancel() -> None:
    async def main(fake: FakeAnthropic) -> tuple[list[Any], Any]:
        client = anthropic.AsyncAnthropic(api_key="test", base_url=fake.url, max_retries=0)
        try:
            params: Any = {"model": MODEL, "max_tokens": 16, "messages": USER}
            requests: Any = [
                {"custom_id": "a", "params": params},
                {"custom_id": "b", "params": params},
            ]
            batch = await client.messages.batches.create(requests=requests)
            lines = [line async for line in await client.messages.batches.results(batch.id)]
            fake.batch_pending_polls = 10
            slow = await client.messages.batches.create(requests=requests[:1])
            canceled = await client.messages.batches.cancel(slow.id)
            return lines, canceled
        finally:
            await client.close()

    with FakeAnthropic() as fake:
        lines, canceled = asyncio.run(main(fake))
        assert fake.batch_requests == 3
    assert sorted(line.custom_id for line in lines) == ["a", "b"]
    assert all(line.result.type == "succeeded" for line in lines)
    assert canceled.processing_status == "ended" and canceled.request_counts.canceled == 1


def test_anthropic_batch_validation() -> None:
    with FakeAnthropic() as fake:
        client = anthropic_client(fake)
        bad: Any = [{"custom_id": "x", "params": {"model": MODEL, "messages": USER}}]
        with pytest.raises(anthropic.BadRequestError, match="max_tokens"):
            client.messages.batches.create(requests=bad)
        with pytest.raises(anthropic.NotFoundError):
            client.messages.batches.retrieve("msgbatch_nope")
        assert fake.batch_requests == 0


# ------------------------------------------------------------------------------------- OpenAI


def test_openai_chat_completion_shape_and_usage() -> None:
    seen: list[tuple[str, str]] = []

    def answer(system_text: str, user_text: str) -> str:
        seen.append((system_text, user_text))
        return "Final decision: LANE_LEFT"

    with FakeOpenAI(answer=answer) as fake:
        done = ask_openai(openai_client(fake))
        assert fake.calls == fake.ok_calls == 1 and fake.usage == done.usage.model_dump(
            include={"prompt_tokens", "completion_tokens", "total_tokens"}
        )
        # A client that appends /v1 itself (base_url without /v1) reaches the same route.
        bare = openai.OpenAI(api_key="test", base_url=fake.url, max_retries=0)
        assert ask_openai(bare, max_tokens=2).choices[0].finish_reason == "length"
    assert done.object == "chat.completion" and done.id.startswith("chatcmpl-")
    assert done.model == "llama-fake" and isinstance(done.created, int)
    choice = done.choices[0]
    assert choice.index == 0 and choice.finish_reason == "stop"
    assert choice.message.role == "assistant" and choice.message.content == answer("", "")
    assert done.usage is not None
    assert done.usage.total_tokens == done.usage.prompt_tokens + done.usage.completion_tokens
    assert seen[0] == ("Drive.", USER[0]["content"])


def test_openai_async_client() -> None:
    async def main(fake: FakeOpenAI) -> str:
        client = openai.AsyncOpenAI(api_key="test", base_url=fake.base_url, max_retries=0)
        try:
            done = await client.chat.completions.create(model="m", messages=USER)
            return done.choices[0].message.content or ""
        finally:
            await client.close()

    with FakeOpenAI() as fake:
        assert asyncio.run(main(fake)) == DEFAULT_ANSWER


def test_openai_429_raised_then_retried() -> None:
    with FakeOpenAI(faults=["429", "429"], retry_after=0.01) as fake:
        with pytest.raises(openai.RateLimitError) as info:
            ask_openai(openai_client(fake))
        assert info.value.status_code == 429 and info.value.code == "rate_limit_exceeded"
        assert info.value.response.headers["retry-after"] == "0.01"
        done = ask_openai(openai_client(fake, max_retries=1))
        assert done.choices[0].message.content == DEFAULT_ANSWER
        assert fake.calls == 3 and fake.ok_calls == 1


@pytest.mark.parametrize(("fault", "status"), [("500", 500), ("503", 503), ("529", 503)])
def test_openai_server_faults(fault: str, status: int) -> None:
    with FakeOpenAI(faults=[fault]) as fake:
        with pytest.raises(openai.InternalServerError) as info:
            ask_openai(openai_client(fake))
    assert info.value.status_code == status and info.value.type == "server_error"


def test_openai_auth() -> None:
    with FakeOpenAI(api_key="right") as fake:
        with pytest.raises(openai.AuthenticationError) as info:
            ask_openai(openai_client(fake))
        assert info.value.code == "invalid_api_key"
        body = {"model": "m", "messages": USER}
        assert httpx.post(fake.base_url + "/chat/completions", json=body).status_code == 401
        fake.require_key = False  # as Ollama: no key at all is fine, a wrong one is not
        assert httpx.post(fake.base_url + "/chat/completions", json=body).status_code == 200
        models = httpx.get(fake.base_url + "/models").json()
        assert models["data"][0]["id"] == "fake-model"
        assert fake.outcomes == ["401", "401", "ok"]


NAMES = ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER"]
ACTION_OBJECT = {
    "type": "object",
    "properties": {"action": {"type": "string", "enum": NAMES}},
    "required": ["action"],
    "additionalProperties": False,
}
GRAMMAR = 'root ::= "{\\"action\\": " ( ' + " | ".join(f'"\\"{n}\\""' for n in NAMES) + ' ) "}"'
FORMS: dict[str, dict[str, Any]] = {
    "json_schema": {
        "response_format": {
            "type": "json_schema",
            "json_schema": {"name": "decision", "strict": True, "schema": ACTION_OBJECT},
        }
    },
    "json_object": {"response_format": {"type": "json_object", "schema": ACTION_OBJECT}},
    "grammar": {"extra_body": {"grammar": GRAMMAR}},
}


@pytest.mark.parametrize("form", sorted(FORMS))
def test_openai_constrained_answer_is_held_to_the_enum(form: str) -> None:
    with FakeOpenAI(answer="LANE_LEFT is blocked, so: Final decision: SLOWER") as fake:
        done = ask_openai(openai_client(fake), **FORMS[form])
        held = ask_openai(openai_client(fake), **FORMS[form], max_tokens=3)
        fake.answer = "no action named at all"
        unnamed = ask_openai(openai_client(fake), **FORMS[form])
        fake.constrain = False  # a server that takes the field and answers freely
        free = ask_openai(openai_client(fake), **FORMS[form])
    assert done.choices[0].message.content == '{"action": "SLOWER"}'  # the name written last
    assert held.choices[0].finish_reason == "length"  # still cut at max_tokens
    assert unnamed.choices[0].message.content == '{"action": "LANE_LEFT"}'  # the enum's first
    assert free.choices[0].message.content == "no action named at all"
    assert fake.calls == fake.ok_calls == 4


def test_openai_json_mode_without_a_schema_answers_json() -> None:
    with FakeOpenAI(answer="Final decision: IDLE") as fake:
        done = ask_openai(openai_client(fake), response_format={"type": "json_object"})
    assert done.choices[0].message.content == '{"answer": "Final decision: IDLE"}'


def test_openai_llama_cpp_python_refuses_json_schema_with_a_500() -> None:
    with FakeOpenAI(server="llama-cpp-python") as fake:
        with pytest.raises(openai.InternalServerError) as info:
            ask_openai(openai_client(fake), **FORMS["json_schema"])
        for form in ("json_object", "grammar"):
            done = ask_openai(openai_client(fake), **FORMS[form])
            assert done.choices[0].message.content == '{"action": "IDLE"}'  # DEFAULT_ANSWER's
        assert fake.outcomes == ["500", "ok", "ok"]
    assert info.value.type == "internal_server_error" and "json_object" in info.value.message
    with pytest.raises(ValueError, match="server must be one of"):
        FakeOpenAI(server="vllm")


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        ({"response_format": {"type": "xml"}}, "response_format.type"),
        ({"response_format": {"type": "json_schema"}}, "json_schema: required"),
        (
            {"response_format": {"type": "json_schema", "json_schema": {"name": "bad name!"}}},
            "json_schema.name",
        ),
        (
            {
                "response_format": {
                    "type": "json_schema",
                    "json_schema": {
                        "name": "d",
                        "strict": True,
                        "schema": {**ACTION_OBJECT, "additionalProperties": True},
                    },
                }
            },
            "'additionalProperties' must be false",
        ),
        ({"response_format": {"type": "json_object", "schema": {"type": "array"}}}, "string enum"),
        ({"extra_body": {"grammar": 'root ::= "yes"'}}, "no quoted action literal"),
        ({"extra_body": {"grammar": 3}}, "grammar: expected a GBNF string"),
        ({**FORMS["json_object"], **FORMS["grammar"]}, "not both"),
    ],
)
def test_openai_constraints_it_cannot_take_are_a_400(extra: dict[str, Any], says: str) -> None:
    with FakeOpenAI() as fake:
        with pytest.raises(openai.BadRequestError, match=re.escape(says)):
            ask_openai(openai_client(fake), **extra)
        assert fake.outcomes == ["400"]


# ------------------------------------------------------------------------------- both fakes


@pytest.mark.parametrize("fake_class", FAKES)
def test_garbage_is_a_plain_200_answer(fake_class: type[FakeAnthropic | FakeOpenAI]) -> None:
    with fake_class(faults=["garbage", "ok"]) as fake:
        assert ask(fake) == GARBAGE_ANSWER
        assert ask(fake) == DEFAULT_ANSWER
        assert fake.ok_calls == 2 and fake.outcomes == ["garbage", "ok"]


@pytest.mark.parametrize("fake_class", FAKES)
def test_timeout_fault_trips_client_timeout(fake_class: type[FakeAnthropic | FakeOpenAI]) -> None:
    fake = fake_class(faults=["timeout"], hang=30.0).start()
    try:
        with pytest.raises(TIMEOUT_ERRORS[fake_class]):
            ask(fake, timeout=0.3)
        assert ask(fake, timeout=5) == DEFAULT_ANSWER  # the hung request blocks nobody
        assert fake.calls == 2 and fake.ok_calls == 1
    finally:
        start = time.monotonic()
        fake.stop()
    assert time.monotonic() - start < 5  # stopping wakes the hung request
    assert fake.outcomes == ["ok", "timeout"]


@pytest.mark.parametrize("fake_class", FAKES)
def test_disconnect_is_a_connection_error(fake_class: type[FakeAnthropic | FakeOpenAI]) -> None:
    errors = (anthropic.APIConnectionError, openai.APIConnectionError)
    with fake_class(faults=["disconnect"]) as fake:
        with pytest.raises(errors) as info:
            ask(fake)
        assert not isinstance(info.value, anthropic.APITimeoutError | openai.APITimeoutError)
        assert fake.calls == 1 and fake.ok_calls == 0


@pytest.mark.parametrize("fake_class", FAKES)
def test_fault_rate_is_seeded(fake_class: type[FakeAnthropic | FakeOpenAI]) -> None:
    def outcomes(seed: int) -> list[str]:
        with fake_class(fault_rate=0.5, fault_kinds=["500", "garbage"], seed=seed) as fake:
            client = client_for(fake)
            for _ in range(12):
                try:
                    ask(fake, client)
                except (anthropic.APIStatusError, openai.APIStatusError):
                    pass
            return fake.outcomes

    first = outcomes(7)
    assert first == outcomes(7)
    assert {"ok", "500", "garbage"} <= set(first)


def test_faults_changed_at_run_time() -> None:
    with FakeAnthropic() as fake:
        client = client_for(fake)
        assert ask(fake, client) == DEFAULT_ANSWER
        fake.faults = ["529"]
        assert fake.faults == ["529"]
        with pytest.raises(anthropic.OverloadedError):
            ask(fake, client)
        fake.set_faults(["garbage"], rate=0.0)
        fake.answer = "Final decision: FASTER"
        assert ask(fake, client) == GARBAGE_ANSWER
        assert ask(fake, client) == "Final decision: FASTER"
        with pytest.raises(ValueError, match="'418'"):
            fake.faults = ["418"]
        with pytest.raises(ValueError, match="fault_rate"):
            FakeOpenAI(fault_rate=1.5)
        assert fake.outcomes == ["ok", "529", "garbage", "ok"]


def test_answer_function_error_is_a_500_and_recorded() -> None:
    def broken(system_text: str, user_text: str) -> str:
        raise KeyError("no such scene")

    with FakeOpenAI(answer=broken) as fake:
        with pytest.raises(openai.InternalServerError):
            ask(fake)
        assert fake.outcomes == ["error"] and isinstance(fake.errors[0], KeyError)


def test_stop_frees_the_port() -> None:
    with FakeOpenAI() as fake:
        port = fake.port
        assert port is not None
        ask(fake)
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port), timeout=1):
        pass
    with pytest.raises(RuntimeError, match="not running"):
        _ = fake.url


def test_fixtures_yield_running_fakes(
    fake_anthropic: FakeAnthropic, fake_openai: FakeOpenAI
) -> None:
    fake_anthropic.answer = "Final decision: SLOWER"
    assert ask(fake_anthropic) == "Final decision: SLOWER"
    assert ask(fake_openai) == DEFAULT_ANSWER


def _imports(package: str) -> set[str]:
    """Top-level names of every module that the files of ``package`` import."""
    import ast
    import pathlib

    from tests.conftest import ROOT

    names: set[str] = set()
    for path in (pathlib.Path(ROOT) / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names


def test_the_fakes_stand_apart_from_the_product() -> None:
    """The fakes are testing tools: they need none of the project's packages (so any of them
    can use the fakes), and the service never imports them (its image does not ship them)."""
    project = {"oracle_service", "trainer", "surrogate", "macbf", "benchmarks", "tests"}
    assert not _imports("fakes") & project
    for package in ("oracle_service", "trainer", "surrogate", "macbf"):
        assert "fakes" not in _imports(package), f"{package} imports the fakes"
