"""The teacher behind the fake Claude: through the SDK, and through the oracle's ``claude`` link."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import anthropic
import httpx
import pytest
from fastapi import FastAPI

from fakes import FakeAnthropic
from fakes.teacher import PromptTeacher
from tests.conftest import highway_obs
from tests.helpers.app import async_app

ROUNDABOUT = {
    "env": "roundabout",
    "kinematics": [[1.0, 20.0, -30.0, 0.0, 8.0], [1.0, 6.0, 9.0, 1.0, -6.0]],
    "ego_lane": 1,
    "vehicle_lanes": [1, 1],
    "last_action": "FASTER",
}


def oracle_on(
    fake: FakeAnthropic, tmp_path: Path
) -> contextlib.AbstractAsyncContextManager[tuple[httpx.AsyncClient, FastAPI]]:
    """The oracle app in-process with the chain ``claude`` alone, pointed at ``fake``."""
    return async_app(
        tmp_path,
        chain="claude",
        anthropic_api_key="sk-test",
        anthropic_base_url=fake.url,
        llm_retries=0,
    )


@pytest.mark.anyio
@pytest.mark.parametrize("profile", ["careful", "assertive"])
@pytest.mark.parametrize(
    "body",
    [
        highway_obs(last_action="IDLE"),  # a slower car 25 m ahead
        highway_obs(others=[[1.0, 80.0, 0.0, 2.0, 0.0]], prompt="minimal"),
        ROUNDABOUT,
    ],
    ids=["highway-close", "highway-free-minimal", "roundabout"],
)
async def test_the_oracle_answers_the_teachers_decision_on_its_own_prompt(
    tmp_path: Path, profile: str, body: dict[str, Any]
) -> None:
    teacher = PromptTeacher(profile)
    with FakeAnthropic(answer=teacher) as fake:
        async with oracle_on(fake, tmp_path) as (http, _app):
            prompt = (await http.post("/prompt", json=body)).json()
            answer = (await http.post("/recommend", json=body)).json()
    expected = teacher.decide(prompt["user"])
    assert (answer["source"], answer["fallback"]) == ("claude", False)
    assert answer["label"] == expected.action
    assert answer["prompt_id"] == prompt["prompt_id"]
    assert answer["rationale"].lower().rstrip(".") == expected.reason.lower().rstrip(".")
    assert fake.outcomes == ["ok"]
    # What the fake was sent is the prompt's user part, read by the teacher unaided.
    assert fake.requests[0]["messages"][-1]["content"] == prompt["user"]


def test_an_unreadable_prompt_is_a_500_error_outcome() -> None:
    """The teacher raises ValueError on text it cannot read; the fake answers 500 and records
    the call as an ``error`` with the exception (the oracle's link then falls through)."""
    with FakeAnthropic(answer=PromptTeacher("careful")) as fake:
        client = anthropic.Anthropic(api_key="test", base_url=fake.url, max_retries=0)
        with pytest.raises(anthropic.InternalServerError):
            client.messages.create(
                model="claude-fake", max_tokens=64,
                messages=[{"role": "user", "content": "Is the road clear?"}],
            )  # fmt: skip
    assert fake.outcomes == ["error"]
    (error,) = fake.errors
    assert isinstance(error, ValueError) and "neither a highway nor a roundabout" in str(error)


@pytest.mark.slow  # python -m fakes.teacher
def test_the_command_serves_the_teacher_until_sigterm() -> None:
    import signal
    import subprocess
    import sys

    from oracle_service.contract.schemas import Observation
    from oracle_service.domain.prompts import build_prompt
    from oracle_service.domain.scene import analyse
    from tests.conftest import free_port

    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "fakes.teacher", "--profile", "assertive", "--port", str(port)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith(f"listening on http://127.0.0.1:{port}")
        prompt = build_prompt(analyse(Observation.model_validate(highway_obs())), "full")
        client = anthropic.Anthropic(api_key="sk-test", base_url=f"http://127.0.0.1:{port}")
        reply = client.messages.create(
            model="claude-sonnet-5-5",
            max_tokens=300,
            system=prompt.system,
            messages=[{"role": "user", "content": prompt.user}],
        )
        expected = PromptTeacher("assertive")(prompt.system, prompt.user)
        assert reply.content[0].text == expected  # type: ignore[union-attr]
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0 and "answered 1 of 1 calls" in out
    bad = subprocess.run(
        [sys.executable, "-m", "fakes.teacher", "--latency", "-1"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "--latency must be >= 0" in bad.stderr
