"""The surrogate tier's batches over real HTTP (issue 27, item 7): a batch answers each item as
``/recommend`` answers it alone, and a prompt is built only where a cache needs its id.

An item the surrogate answers with no cache link before it needs no cache key (the surrogate's
answers are not cached), so its ``prompt_id`` is null and its prompt text is never built; an
item a teacher answers (its answer is cached) or that a cache link looked up carries the id
that ``/prompt`` gives.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import httpx
import pandas as pd
import pytest

from oracle_service.contract.schemas import Observation
from oracle_service.domain.features import Batch
from oracle_service.surrogate_model import load

pytestmark = pytest.mark.integration
ADMIN = {"X-Admin-Key": "admin-secret"}


def without_latency(answer: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in answer.items() if k != "latency_ms"}


def test_batches_equal_single_answers_and_build_prompts_only_for_a_cache(
    oracle_server, model_file: Path, labeled_frame: pd.DataFrame
) -> None:
    bodies = [json.loads(o) for o in labeled_frame["observation"][:48]]
    bodies.append(  # an env the surrogate passes on
        {"env": "roundabout", "kinematics": [[1, 2, 50, 0, -8]], "ego_lane": 0,
         "vehicle_lanes": [0], "lanes_count": 2}
    )  # fmt: skip
    _, confidence = load(model_file).predict(
        Batch.of([Observation.model_validate(b) for b in bodies[:-1]])
    )
    threshold = float(sorted(confidence)[len(confidence) // 2])  # about half go on
    server = oracle_server(
        ORACLE_CHAIN="surrogate,heuristic",
        ORACLE_SURROGATE_PATH=str(model_file),
        ORACLE_ADMIN_KEY="admin-secret",
    )
    with httpx.Client(base_url=server.url, timeout=30) as client:
        ids = [client.post("/prompt", json=b).json()["prompt_id"] for b in bodies]
        for chain in (["surrogate", "heuristic"], ["cache", "surrogate", "heuristic"]):
            put = {"chain": chain, "surrogate_min_confidence": threshold}
            assert client.put("/backend", json=put, headers=ADMIN).status_code == 200
            batch = client.post("/recommend/batch", json={"items": bodies}).json()["items"]
            alone = [client.post("/recommend", json=b).json() for b in bodies]
            assert [without_latency(a) for a in batch] == [without_latency(a) for a in alone]
            # The heuristic's answers of the first chain are cached: the second finds them.
            taught = "cache" if chain[0] == "cache" else "heuristic"
            assert {a["source"] for a in batch} == {"surrogate", taught}
            assert batch[-1]["source"] == taught
            for answer, pid in zip(batch, ids, strict=True):
                if answer["source"] == "surrogate" and chain[0] != "cache":
                    assert answer["prompt_id"] is None, answer
                else:
                    assert answer["prompt_id"] == pid, answer
