"""The routes behind ``GET /dashboard``, in process: ``/stats`` says what ``/metrics`` says,
``GET /label`` lists the jobs, ``/backend/swaps`` the models served with their scores, and the
page and its files need no key, hold none and name no other site.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families
from pydantic import ValidationError

from oracle_service.jobs import JobStore
from oracle_service.settings import Settings
from tests.conftest import distinct_observations
from tests.helpers.app import sync_app

KEY, ADMIN = "k-dash", "a-dash"


def model_file(path: Path, data: str, scores: dict[str, float]) -> Path:
    """A small decision tree the oracle serves, with ``scores`` in its metadata."""
    from sklearn.tree import DecisionTreeClassifier

    from oracle_service.domain import features as F
    from oracle_service.surrogate_model import save

    rng = np.random.default_rng(1)
    X = rng.normal(size=(40, len(F.FEATURE_NAMES["raw"])))
    model = DecisionTreeClassifier(max_depth=2, random_state=0).fit(X, np.arange(40) % 2)
    meta = {
        "feature_set": "raw",
        "classes": [1, 4],
        "data_sha256": f"sha256:{data * 16}",
        "model": "tree",
        "scores": scores,
        "recommended_min_confidence": 0.75,
        "train_rows": 40,
    }
    return save(path, model, meta)


def client(tmp_path: Path, **settings: Any) -> contextlib.AbstractContextManager[TestClient]:
    settings.setdefault("chain", "cache,heuristic")
    return sync_app(tmp_path, **settings)


def metrics_of(text: str) -> dict[str, list[tuple[dict[str, str], float]]]:
    out: dict[str, list[tuple[dict[str, str], float]]] = {}
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            out.setdefault(sample.name, []).append((sample.labels, sample.value))
    return out


def test_stats_say_what_metrics_says(tmp_path: Path) -> None:
    with client(tmp_path) as http:
        for body in distinct_observations(7) * 2:
            assert http.post("/recommend", json=body).status_code == 200
        http.post("/recommend", json={"env": "highway"})  # a 422, counted by route
        stats = http.get("/stats").json()
        metrics = metrics_of(http.get("/metrics").text)
    answers = {
        (labels["source"], labels["fallback"]): v for labels, v in metrics["oracle_answers_total"]
    }
    assert stats["answers"] == {
        "cache": {
            "answered": 7,
            "fallback": 0,
            "deferred": 0,
            "latency_sum_s": pytest.approx(stats["answers"]["cache"]["latency_sum_s"]),
        },
        "heuristic": {
            "answered": 7,
            "fallback": 0,
            "deferred": 0,
            "latency_sum_s": pytest.approx(stats["answers"]["heuristic"]["latency_sum_s"]),
        },
    }
    assert answers == {("cache", "false"): 7.0, ("heuristic", "false"): 7.0}
    sums = {labels["source"]: v for labels, v in metrics["oracle_answer_latency_seconds_sum"]}
    for source, row in stats["answers"].items():
        assert math.isclose(row["latency_sum_s"], sums[source], rel_tol=1e-6), source
    assert stats["cache"] == {"hits": 7, "misses": 7, "hit_ratio": 0.5}
    assert stats["passes"] == {"cache": {"miss": 7}}
    assert stats["requests"]["/recommend"] == {"200": 14, "422": 1}
    assert stats["teacher_queue"] == {"depth": 0, "offers": {}, "asks": {}, "calls_in_window": 0}
    assert stats["chain_swaps"] == 0
    assert stats["tensorboard_url"] == "http://localhost:6006/"
    assert stats["replica"].endswith(f"-{os.getpid()}")
    assert stats["started"] <= stats["now"] <= time.time()


def test_label_lists_the_last_jobs_and_every_running_one(tmp_path: Path) -> None:
    with client(tmp_path) as http:
        store: JobStore = http.app.state.jobs.store  # type: ignore[attr-defined]
        item = '{"env": "highway", "kinematics": [[1, 100, 4, 25, 0]]}'
        # The embedded store's methods run in threads: any event loop of this thread drives them.
        oldest = asyncio.run(store.create([item] * 3, "heuristic", "online"))  # left running
        ids = [asyncio.run(store.create([item] * (2 + i), None, "online")) for i in range(3)]
        for job_id in ids:
            asyncio.run(store.finish(job_id, "done"))
        done, failed = [(0, 4, "SLOWER", "heuristic")], [(1, "no answer")]
        asyncio.run(store.record(ids[2], done=done, failed=failed))
        listed = http.get("/label", params={"limit": 2}).json()
        assert [job["job_id"] for job in listed["jobs"]] == [ids[2], ids[1], oldest]
        assert listed["running"] == 1
        newest = listed["jobs"][0]
        assert newest["done"] == 1 and newest["failed"] == 1 and newest["total"] == 4
        assert newest["state"] == "done" and newest["finished"] >= newest["created"]
        assert listed["jobs"][2]["finished"] is None and listed["jobs"][2]["backend"] == "heuristic"
        assert len(http.get("/label").json()["jobs"]) == 4
        for bad in (0, 201, "x"):
            refused = http.get("/label", params={"limit": bad})
            assert refused.status_code == 422 and "limit" in refused.text, bad


def test_swaps_list_the_models_served_with_their_scores(tmp_path: Path) -> None:
    first = model_file(tmp_path / "first.skops", "c", {"accuracy": 0.9, "macro_f1": 0.61})
    second = model_file(
        tmp_path / "second.skops", "d", {"accuracy": 0.8, "macro_f1": math.nan, "n": 3}
    )
    with client(tmp_path, surrogate_path=first, admin_key=ADMIN) as http:
        one = http.get("/backend/swaps").json()
        put = http.put(
            "/backend",
            headers={"X-Admin-Key": ADMIN},
            json={
                "chain": ["cache", "heuristic"],
                "surrogate_min_confidence": 0.9,
                "surrogate_path": str(second),
            },
        )
        assert put.status_code == 200, put.text
        two = http.get("/backend/swaps").json()
    assert [s["file"] for s in one["swaps"]] == ["first.skops"]
    assert [s["file"] for s in two["swaps"]] == ["second.skops", "first.skops"]
    assert two["serving"] == two["swaps"][0]["model_id"] == "tree/raw@dddddddd"
    assert two["swaps"][1]["scores"] == {"accuracy": 0.9, "macro_f1": 0.61}
    assert two["swaps"][0]["scores"] == {"accuracy": 0.8, "n": 3.0}  # NaN is no JSON
    assert two["swaps"][0]["recommended_min_confidence"] == 0.75
    assert two["swaps"][0]["train_rows"] == 40
    assert two["swaps"][0]["at"] >= two["swaps"][1]["at"]
    assert str(tmp_path) not in str(two)  # the file by its name only
    assert two["replica"] == one["replica"]


_URL = re.compile(r"""(?:https?:)?//[A-Za-z0-9.-]+""")


def test_the_page_needs_no_key_holds_none_and_names_no_other_site(tmp_path: Path) -> None:
    with client(tmp_path, api_key=KEY) as http:
        for path, kind in (
            ("/dashboard", "text/html"),
            ("/dashboard/dashboard.js", "text/javascript"),
            ("/dashboard/dashboard.css", "text/css"),
        ):
            got = http.get(path)
            assert got.status_code == 200 and got.headers["content-type"].startswith(kind), path
            assert "default-src 'none'" in got.headers["content-security-policy"]
            assert KEY not in got.text
            # The SVG namespace is a name, not a place anything is loaded from.
            named = set(_URL.findall(got.text.replace("http://www.w3.org/2000/svg", "")))
            assert not named, (path, named)
        for path in ("/stats", "/label", "/backend/swaps"):
            assert http.get(path).status_code == 401, path
            assert http.get(path, headers={"X-API-Key": KEY}).status_code == 200, path
        slash = http.get("/dashboard/", follow_redirects=False)  # no key: back to the page
        assert slash.status_code == 307 and slash.headers["location"] == "../dashboard"
        html = http.get("/dashboard").text
        assert 'src="dashboard/dashboard.js"' in html and 'href="dashboard/dashboard.css"' in html
        paths = http.get("/openapi.json", headers={"X-API-Key": KEY}).json()["paths"]
    assert {"/dashboard", "/stats", "/backend/swaps"} <= set(paths)
    assert "get" in paths["/label"] and "post" in paths["/label"]
    assert "/dashboard/dashboard.js" not in paths
    assert "security" not in paths["/dashboard"]["get"]


def test_the_tensorboard_url_is_an_http_url_or_nothing() -> None:
    assert Settings(tensorboard_url="").tensorboard_url is None
    assert Settings(tensorboard_url=" https://tb:6006/ ").tensorboard_url == "https://tb:6006/"
    with pytest.raises(ValidationError, match="ORACLE_TENSORBOARD_URL must be an http"):
        Settings(tensorboard_url="javascript:alert(1)")


def test_the_page_and_its_files_are_package_data() -> None:
    """A wheel (the oracle's image installs one) carries every file the page is made of."""
    import fnmatch
    import tomllib

    from oracle_service.http.routers.dashboard import ASSETS

    root = Path(__file__).resolve().parents[2]
    pyproject = tomllib.loads((root / "pyproject.toml").read_text())
    globs = pyproject["tool"]["setuptools"]["package-data"]["oracle_service"]
    files = sorted(p.name for p in (root / "oracle_service" / "static").iterdir())
    assert files == sorted(["dashboard.html", *ASSETS])
    for name in files:
        assert any(fnmatch.fnmatch(f"static/{name}", glob) for glob in globs), name


def history_of(http: TestClient, *, after: float = 0.0, count: int = 1) -> dict[str, Any]:
    """``GET /stats/history`` once it holds ``count`` samples taken after ``after``."""
    deadline = time.monotonic() + 30
    while True:
        got = http.get("/stats/history")
        assert got.status_code == 200, got.text
        history = got.json()
        if sum(s["t"] > after for s in history["samples"]) >= count:
            return history
        assert time.monotonic() < deadline, f"fewer than {count} samples after {after}: {history}"
        time.sleep(0.02)


def test_the_history_samples_the_counters_and_the_budget_from_the_start(tmp_path: Path) -> None:
    """A page opened late draws the past: the service samples its counters by itself."""
    with client(tmp_path, history_every_s=0.05, budget_calls=9) as http:
        first = history_of(http)["samples"][0]  # taken at start, before any ask
        assert first["answers"] == {} and first["llm_calls"] == 0 and first["refused"] == 0
        for body in distinct_observations(5) * 2:
            assert http.post("/recommend", json=body).status_code == 200
        asked = time.time()
        history = history_of(http, after=asked, count=2)
        stats, budget = http.get("/stats").json(), http.get("/budget").json()
        paths = http.get("/openapi.json").json()
    samples = history["samples"]
    assert history["replica"] == stats["replica"]
    assert history["every_s"] == 0.05 and history["keep"] == 360
    times = [s["t"] for s in samples]
    assert times == sorted(times) and len(samples) >= 3
    documented = paths["components"]["schemas"]["HistorySample"]["properties"]
    assert all(set(s) == set(documented) for s in samples)
    last = samples[-1]
    assert last["answers"] == {k: v["answered"] for k, v in stats["answers"].items()}
    assert last["answers"] == {"cache": 5, "heuristic": 5}
    assert (last["cache_hits"], last["cache_misses"]) == (5, 5)
    assert (last["fallback"], last["deferred"]) == (0, 0)
    assert (last["llm_calls"], last["spent_usd"]) == (budget["calls"], budget["spent_usd"])
    assert (last["queue_depth"], last["queue_dropped"]) == (0, 0)
    assert "get" in paths["paths"]["/stats/history"]


def test_the_history_keeps_its_last_samples_only(tmp_path: Path) -> None:
    from oracle_service.http.history import RateHistory
    from oracle_service.metrics import Metrics

    metrics = Metrics()
    clock = iter(range(100, 200))
    views = [{"depth": 0, "dropped": 0}] * 20

    history = RateHistory(
        metrics,
        10.0,
        budget=None,
        queue=lambda: views[0],  # type: ignore[arg-type,return-value]
        keep=4,
        clock=lambda: float(next(clock)),
    )
    for n in range(7):
        metrics.answered_many("heuristic", n % 2 == 1, 0.001, 1)
        asyncio.run(history.sample())
    assert [s.t for s in history.samples] == [103.0, 104.0, 105.0, 106.0]
    assert [s.answers["heuristic"] for s in history.samples] == [4, 5, 6, 7]
    assert [s.fallback for s in history.samples] == [2, 2, 3, 3]
    assert history.samples[-1].llm_calls is None  # no ledger: no budget figures
    with pytest.raises(ValueError, match="at least 2 samples"):
        RateHistory(metrics, 1.0, budget=None, queue=lambda: views[0], keep=1)  # type: ignore[arg-type,return-value]
    with pytest.raises(ValueError, match="interval must be over 0 s"):
        RateHistory(metrics, 0.0, budget=None, queue=lambda: views[0])  # type: ignore[arg-type,return-value]


def test_a_budget_that_does_not_answer_leaves_nulls_and_the_history_goes_on(
    tmp_path: Path,
) -> None:
    """The shared store away: its figures are null in the samples taken meanwhile."""
    from oracle_service.errors import StoreUnavailable
    from oracle_service.http.history import RateHistory
    from oracle_service.metrics import Metrics

    with client(tmp_path) as http:
        ledger = http.app.state.ledger  # type: ignore[attr-defined]
        away = [False]

        async def state() -> Any:
            if away[0]:
                raise StoreUnavailable("the store does not answer (test)")
            return await ledger.state()

        history = RateHistory(
            Metrics(),
            1.0,
            budget=state,
            queue=http.app.state.chain.queue.view,  # type: ignore[attr-defined]
        )
        for down in (False, True, True, False):
            away[0] = down
            http.portal.call(history.sample)  # type: ignore[union-attr]
    assert [s.llm_calls for s in history.samples] == [0, None, None, 0]
