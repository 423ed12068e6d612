"""Asynchronous mode with a surrogate loaded: its guess stands in; the least sure go first."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from fakes import FakeAnthropic
from oracle_service.contract.schemas import Observation
from oracle_service.domain.features import Batch
from oracle_service.surrogate_model import load
from tests.helpers.llm import DECIDE, claude_settings, llm_app

pytestmark = pytest.mark.anyio


async def test_the_surrogate_guess_stands_in_and_low_margins_go_first(
    tmp_path: Path, model_file: Path, labeled_frame: pd.DataFrame
) -> None:
    bodies = [json.loads(o) for o in labeled_frame["observation"][:12]]
    observations = [Observation.model_validate(b) for b in bodies]
    actions, _, margins = load(model_file).predict_with_margin(Batch.of(observations))
    with FakeAnthropic(answer=DECIDE, latency=0.2) as fake:
        settings = claude_settings(
            fake,
            chain="cache,surrogate,claude,heuristic",
            chain_mode="async",
            surrogate_path=model_file,
            surrogate_min_confidence=1.0,  # nothing is sure enough: every item is deferred
            llm_concurrency=1,
        )
        async with llm_app(tmp_path, **settings) as (http, app):
            # One batch: every item is offered before the worker picks the first.
            batch = await http.post("/recommend/batch", json={"items": bodies})
            answers = batch.json()["items"]
            texts = [(await http.post("/prompt", json=b)).json()["user"] for b in bodies]
            assert await app.state.chain.queue.drained(timeout=30)
    assert [a["source"] for a in answers] == ["surrogate"] * len(bodies)
    assert all(a["deferred"] and not a["fallback"] for a in answers)
    assert [a["action"] for a in answers] == actions.tolist()
    # Every distinct prompt was asked once, the smallest margin first.
    asked = [texts.index(r["messages"][0]["content"]) for r in fake.requests]
    assert sorted(asked) == sorted({texts.index(t) for t in texts})
    assert [margins[i] for i in asked] == sorted(margins[i] for i in asked)
