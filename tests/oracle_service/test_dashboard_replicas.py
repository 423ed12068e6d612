"""Behind the balancer: what the dashboard reads from two replicas on one real Redis.

The shared figures (the budget, the label jobs) are the store's, the same from either replica;
the figures of one process (``/stats``, ``/backend/swaps``) name the replica that answered.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.conftest import distinct_observations
from tests.helpers.app import sync_app
from tests.helpers.jobs import wait_done

pytestmark = [pytest.mark.slow, pytest.mark.integration]  # Redis, the label worker's pool


def replica(tmp_path: Path, name: str, url: str) -> contextlib.AbstractContextManager[TestClient]:
    settings = {"store": url, "cache_dir": tmp_path / name, "chain": "cache,heuristic"}
    return sync_app(tmp_path, **settings, budget_calls=7)


def test_shared_figures_are_the_stores_and_the_others_name_their_replica(
    tmp_path: Path, redis_server: Any
) -> None:
    with (
        replica(tmp_path, "a", redis_server.url) as a,
        replica(tmp_path, "b", redis_server.url) as b,
    ):
        for body in distinct_observations(3):
            assert a.post("/recommend", json=body).status_code == 200
        first = a.post("/label", json={"items": distinct_observations(4), "backend": "heuristic"})
        second = a.post("/label", json={"items": distinct_observations(2), "backend": "heuristic"})
        for job in (first.json(), second.json()):
            assert wait_done(b, job["job_id"], timeout=60, poll=0.1)["done"] == job["total"]
        on_a, on_b = a.get("/label").json(), b.get("/label").json()
        assert on_a == on_b
        assert [j["job_id"] for j in on_b["jobs"]] == [
            second.json()["job_id"],
            first.json()["job_id"],
        ]
        assert [(j["done"], j["total"], j["state"]) for j in on_b["jobs"]] == [
            (2, 2, "done"),
            (4, 4, "done"),
        ]
        assert [j["job_id"] for j in b.get("/label?limit=1").json()["jobs"]] == [
            second.json()["job_id"]
        ]
        budget_a, budget_b = a.get("/budget").json(), b.get("/budget").json()
        for name in ("limit_calls", "calls", "remaining_calls", "spent_usd", "refused"):
            assert budget_a[name] == budget_b[name], name
        assert budget_b["limit_calls"] == 7
        stats_a, stats_b = a.get("/stats").json(), b.get("/stats").json()
        store_a = a.app.state.shared.store.replica  # type: ignore[attr-defined]
        store_b = b.app.state.shared.store.replica  # type: ignore[attr-defined]
        assert (stats_a["replica"], stats_b["replica"]) == (store_a, store_b)
        assert store_a != store_b
        assert (
            stats_a["answers"]["cache"]["answered"] + stats_a["answers"]["heuristic"]["answered"]
            >= 3
        )  # the asks, and the label worker's answers counted on the replica that ran them
        assert "/recommend" in stats_a["requests"] and "/recommend" not in stats_b["requests"]
        assert b.get("/backend/swaps").json()["replica"] == store_b
