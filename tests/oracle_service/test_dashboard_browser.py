"""``GET /dashboard`` in a real browser (headless Chromium over CDP) against a real oracle.

The oracle teaches with a fake Claude under a budget of 40 calls, asked a few hundred times, so
the page has a cache, an LLM, heuristic fallbacks and a spent budget to show; it has an API key
(the page asks for it once; given a wrong one, it says so and asks again only from its button),
a label job and two surrogate models served one after the other. The figures the page shows are
read from its DOM and compared with the JSON routes. Then one route is made unreachable (the
browser's requests to ``/label`` fail) and then the whole oracle is stopped: the page says so
each time and keeps its last figures.

``DASHBOARD_SCREENSHOT=<path>`` copies the screenshot there (``make docs-screenshot``).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.conftest import distinct_observations
from tests.helpers.browser import browser

pytestmark = [pytest.mark.slow, pytest.mark.integration]

KEY, ADMIN = "dashboard-key", "dashboard-admin"
CALLS = 40  # the LLM budget [calls]: spent by the asks below
TENSORBOARD = "http://tensorboard.invalid:6006/"
FIGURES = (
    "Object.fromEntries([...document.querySelectorAll('[data-figure]')]"
    ".map((e) => [e.dataset.figure, e.textContent]))"
)
PANELS = (
    "['budget', 'answers', 'queue', 'jobs', 'surrogate']"
    ".map((id) => document.getElementById(id).dataset.state)"
)


def model_file(path: Path, data: str, macro_f1: float) -> Path:
    """A small decision tree the oracle serves, with the held-out scores surrogate.fit writes."""
    from sklearn.tree import DecisionTreeClassifier

    from oracle_service.domain import features as F
    from oracle_service.surrogate_model import save

    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, len(F.FEATURE_NAMES["raw"])))
    model = DecisionTreeClassifier(max_depth=3, random_state=0).fit(X, np.arange(60) % 3)
    meta = {
        "feature_set": "raw",
        "classes": [1, 3, 4],
        "data_sha256": f"sha256:{data * 16}",
        "model": "tree",
        "scores": {"accuracy": 0.875, "macro_f1": macro_f1},
        "recommended_min_confidence": 0.8,
        "train_rows": 60,
    }
    return save(path, model, meta)


def usd(x: float | None) -> str:
    return "unlimited" if x is None else f"${x:.4f}"


def count(n: int | None) -> str:
    return "unlimited" if n is None else str(n)


def expected(routes: dict[str, Any]) -> dict[str, str]:
    """What the page must show, from the JSON routes."""
    b, s, q = routes["budget"], routes["stats"], routes["budget"]["queue"]
    want = {
        "replica": s["replica"],
        "version": s["version"],
        "budget.calls": count(b["calls"]),
        "budget.limit_calls": count(b["limit_calls"]),
        "budget.spent_usd": usd(b["spent_usd"]),
        "budget.limit_usd": usd(b["limit_usd"]),
        "budget.remaining_calls": count(b["remaining_calls"]),
        "budget.remaining_usd": usd(b["remaining_usd"]),
        "budget.reserved_calls": count(b["reserved_calls"]),
        "budget.reserved_usd": usd(b["reserved_usd"]),
        "budget.uncertain_usd": usd(b["uncertain_usd"]),
        "budget.refused": count(b["refused"]),
        "budget.tokens.input": count(b["tokens"]["input"]),
        "budget.tokens.output": count(b["tokens"]["output"]),
        "answers.replica": s["replica"],
        "answers.total": str(sum(a["answered"] for a in s["answers"].values())),
        "answers.fallback": str(sum(a["fallback"] for a in s["answers"].values())),
        "answers.deferred": str(sum(a["deferred"] for a in s["answers"].values())),
        "cache.hit_ratio": f"{100 * s['cache']['hit_ratio']:.1f}%",
        "cache.hits": str(s["cache"]["hits"]),
        "cache.misses": str(s["cache"]["misses"]),
        "queue.mode": q["mode"],
        "queue.pace": f"unpaced: {q['calls_in_window']} asks in {q['window_s']:g} s"
        if q["calls_per_window"] is None
        else f"{q['calls_in_window']} of {q['calls_per_window']} asks per {q['window_s']:g} s",
        "queue.failed": str(sum(q["failed"].values())),
        "jobs.running": str(routes["jobs"]["running"]),
        "backend.chain": " → ".join(routes["backend"]["chain"]),
        "backend.mode": routes["backend"]["mode"],
        "backend.threshold": f"{routes['backend']['surrogate_min_confidence']:g}",
        "swaps.replica": routes["swaps"]["replica"],
        "swaps.serving": routes["swaps"]["serving"] or "none",
    }
    for name in ("depth", "capacity", "in_flight", "queued", "duplicates", "dropped", "evicted"):
        want[f"queue.{name}"] = str(q[name])
    for name in ("asked", "answered"):
        want[f"queue.{name}"] = str(q[name])
    for source, a in s["answers"].items():
        want[f"answers.{source}"] = str(a["answered"])
        want[f"answers.{source}.fallback"] = str(a["fallback"])
        want[f"answers.{source}.deferred"] = str(a["deferred"])
    for job in routes["jobs"]["jobs"]:
        want[f"job.{job['job_id']}.state"] = job["state"]
        want[f"job.{job['job_id']}.done"] = f"{job['done']} / {job['total']}"
        want[f"job.{job['job_id']}.failed"] = str(job["failed"])
    for i, swap in enumerate(routes["swaps"]["swaps"]):
        want[f"swap.{i}.model_id"] = swap["model_id"]
        want[f"swap.{i}.scores"] = ", ".join(f"{k} {v:.3f}" for k, v in swap["scores"].items())
        want[f"swap.{i}.threshold"] = f"{swap['recommended_min_confidence']:g}"
    return want


def read_routes(url: str) -> dict[str, Any]:
    headers = {"X-API-Key": KEY}
    paths = {
        "budget": "/budget",
        "stats": "/stats",
        "backend": "/backend",
        "swaps": "/backend/swaps",
        "jobs": "/label?limit=10",
    }
    routes = {}
    for name, path in paths.items():
        response = httpx.get(url + path, headers=headers, timeout=10)
        assert response.status_code == 200, (path, response.text)
        routes[name] = response.json()
    return routes


def test_the_dashboard_shows_what_the_routes_say(
    oracle_server: Any, fake_anthropic: Any, tmp_path: Path
) -> None:
    first = model_file(tmp_path / "models" / "first.skops", "a", 0.71)
    second = model_file(tmp_path / "models" / "second.skops", "b", 0.83)
    server = oracle_server(
        ORACLE_CHAIN="cache,claude,heuristic",
        ANTHROPIC_API_KEY="sk-test",
        ANTHROPIC_BASE_URL=fake_anthropic.url,
        ORACLE_BUDGET_CALLS=str(CALLS),
        ORACLE_API_KEY=KEY,
        ORACLE_ADMIN_KEY=ADMIN,
        ORACLE_SURROGATE_PATH=str(first),
        ORACLE_TENSORBOARD_URL=TENSORBOARD,
        ORACLE_HISTORY_EVERY_S="0.2",
    )
    http = httpx.Client(base_url=server.url, headers={"X-API-Key": KEY}, timeout=30)
    observations = distinct_observations(150)
    for body in observations:  # the budget spent after 40; the heuristic falls back
        assert http.post("/recommend", json=body).status_code == 200
    swapped = http.put(
        "/backend",
        headers={"X-Admin-Key": ADMIN},
        json={
            "chain": ["cache", "claude", "heuristic"],
            "surrogate_min_confidence": 0.9,
            "surrogate_path": str(second),
        },
    )
    assert swapped.status_code == 200, swapped.text
    job = http.post("/label", json={"items": observations[:20], "backend": "heuristic"}).json()
    deadline = time.monotonic() + 60
    while http.get(f"/label/{job['job_id']}").json()["state"] == "running":
        assert time.monotonic() < deadline, "the label job did not finish"
        time.sleep(0.1)

    with browser(tmp_path) as page:
        dialogs: list[str] = []
        keys = ["a-wrong-key", KEY]  # what the user types at each prompt

        def answer_the_prompt(params: dict[str, Any]) -> None:
            dialogs.append(params["message"])
            page.send("Page.handleJavaScriptDialog", accept=True, promptText=keys[len(dialogs) - 1])

        page.on("Page.javascriptDialogOpening", answer_the_prompt)
        page.call("Log.enable")  # the browser's own complaints (a refused load, say)
        opened = time.time()
        page.call("Page.navigate", url=server.url + "/dashboard?every=0.5")
        # A wrong key: every panel says why it has no figures; the page does not ask again.
        page.wait_for("document.body && Number(document.body.dataset.polls) >= 4", timeout=60)
        assert len(dialogs) == 1 and "needs its API key" in dialogs[0], dialogs
        assert page.evaluate(PANELS) == ["error"] * 5
        problems = page.evaluate(
            "[...document.querySelectorAll('.problem')].map((p) => p.textContent).join(' | ')"
        )
        assert "answered 403: wrong X-API-Key" in problems or "answered 401" in problems, problems
        assert "needs its API key" in page.evaluate("document.getElementById('banner').textContent")
        assert page.evaluate("sessionStorage.getItem('oracle-api-key')") is None  # dropped
        # The header's button asks again; with the right key the figures come.
        page.evaluate("document.getElementById('key-button').click()")
        page.wait_for(f"{PANELS}.every((s) => s === 'ok')", timeout=30)
        assert page.evaluate("document.getElementById('key-button').hidden") is True
        # Opened after the asks, the page draws them from the oracle's history (the samples
        # taken since it started), not only from its own reads.
        page.wait_for("document.body.dataset.history !== undefined", timeout=30)
        assert int(page.evaluate("document.body.dataset.history")) >= 5
        since = float(page.evaluate("document.body.dataset.since"))
        assert since < opened - 1.0, (since, opened)
        for body in observations:  # 150 more while the page reads: LLM answers now cached
            assert http.post("/recommend", json=body).status_code == 200
            time.sleep(0.01)
        polls = page.evaluate("Number(document.body.dataset.polls)")
        page.wait_for(f"Number(document.body.dataset.polls) >= {polls + 2}")

        routes = read_routes(server.url)
        shown = page.evaluate(FIGURES)
        want = expected(routes)
        assert {name: shown.get(name) for name in want} == want
        # The budget is spent (fake Claude answered 40 times; the rest fell back): it says so.
        assert routes["stats"]["answers"]["cache"]["answered"] == CALLS
        assert routes["budget"]["remaining_calls"] == 0 and routes["budget"]["calls"] == CALLS
        assert routes["stats"]["answers"]["claude"]["answered"] == CALLS
        assert routes["stats"]["answers"]["heuristic"]["fallback"] > 0
        assert page.evaluate("document.getElementById('budget-spent').hidden") is False
        assert "LLM budget is spent" in page.evaluate(
            "document.getElementById('banner').textContent"
        )
        # Two models served, newest first, with the scores their files carry.
        assert [s["scores"]["macro_f1"] for s in routes["swaps"]["swaps"]] == [0.83, 0.71]
        assert shown["swap.0.scores"] == "accuracy 0.875, macro_f1 0.830"
        assert len(routes["jobs"]["jobs"]) == 1 and shown[f"job.{job['job_id']}.done"] == "20 / 20"
        assert page.evaluate("document.getElementById('tensorboard').href") == TENSORBOARD
        # The key was asked for once, then by the button, and lives in this tab's
        # sessionStorage, nowhere else.
        assert len(dialogs) == 2, dialogs
        assert page.evaluate("sessionStorage.getItem('oracle-api-key')") == KEY
        assert page.evaluate("localStorage.length") == 0
        assert page.evaluate("document.cookie") == ""
        assert KEY not in httpx.get(server.url + "/dashboard").text
        # The script threw nothing, and the browser refused nothing the page loads.
        thrown = [e for e in page.events if e["method"] == "Runtime.exceptionThrown"]
        assert not thrown, thrown[0]
        said = [e["params"]["entry"] for e in page.events if e["method"] == "Log.entryAdded"]
        assert not [e for e in said if "Content Security Policy" in e.get("text", "")], said
        page.wait_for("document.querySelector('#answers-chart polyline') !== null")
        shot = page.screenshot(tmp_path / "dashboard.png")
        if os.environ.get("DASHBOARD_SCREENSHOT"):
            target = Path(os.environ["DASHBOARD_SCREENSHOT"])
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, target)
        assert shot.stat().st_size > 20_000

        # One route unreachable: its panel says so and keeps its rows; the others go on.
        def refuse(params: dict[str, Any]) -> None:
            page.send(
                "Fetch.failRequest", requestId=params["requestId"], errorReason="ConnectionRefused"
            )

        page.on("Fetch.requestPaused", refuse)
        page.call("Fetch.enable", patterns=[{"urlPattern": "*/label?*"}])
        page.wait_for("document.getElementById('jobs').dataset.state === 'error'")
        problem = page.evaluate("document.querySelector('#jobs .problem').textContent")
        assert "/label?limit=10 unreachable" in problem and "figures below are those of" in problem
        states = page.evaluate(PANELS)
        assert states == ["ok", "ok", "ok", "error", "ok"], states
        assert page.evaluate("document.querySelectorAll('tr[data-job]').length") == 1
        kept = page.evaluate(FIGURES)
        assert {name: kept.get(name) for name in want} == want

        # The whole oracle away: the page says so and still shows the last figures.
        server.stop()
        page.wait_for(
            "document.getElementById('banner').textContent.includes('does not answer')",
            timeout=30,
        )
        page.wait_for(f"{PANELS}.every((s) => s === 'error')")
        kept = page.evaluate(FIGURES)
        assert {name: kept.get(name) for name in want} == want
        assert page.evaluate("document.querySelectorAll('#answers-rows tr').length") >= 3
        (tmp_path / "figures.json").write_text(json.dumps(kept, indent=1))
