"""The HTTP app in-process (FastAPI's TestClient runs the real lifespan and middleware)."""

from __future__ import annotations

import functools
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi import Request

from oracle_service.contract.schemas import Observation
from oracle_service.domain import heuristic
from oracle_service.domain.scene import analyse
from oracle_service.links import heuristic as heuristic_link
from oracle_service.settings import Settings
from tests.conftest import ROOT, distinct_observations, highway_obs

ADMIN = {"X-Admin-Key": "admin-secret"}


@pytest.fixture
def make_client(app_client):
    """``app_client`` with the admin key ``admin-secret`` unless a test gives another."""
    return functools.partial(app_client, admin_key="admin-secret")


@pytest.fixture
def client(make_client):
    return make_client(chain="cache,heuristic")


def test_recommend_then_cache(client):
    body = highway_obs(last_action="FASTER")
    first = client.post("/recommend", json=body)
    assert first.status_code == 200
    rec = first.json()
    assert rec["source"] == "heuristic" and rec["fallback"] is False
    expected = heuristic.decide(analyse(Observation(**body))).action
    assert (rec["label"], rec["action"]) == (expected.name, int(expected))
    assert rec["prompt_id"].startswith("sha256:") and len(rec["prompt_id"]) == 7 + 64
    assert rec["rationale"]
    again = client.post("/recommend", json=body).json()
    assert again["source"] == "cache"
    assert (again["action"], again["prompt_id"]) == (rec["action"], rec["prompt_id"])
    # A near-identical scene (within the prompt's rounding) shares the cache entry.
    jittered = highway_obs(others=[[1.0, 30.2, 0.0, -5.1, 0.0]], last_action="FASTER")
    assert client.post("/recommend", json=jittered).json()["source"] == "cache"


def test_batch_keeps_order_and_matches_single_answers(client):
    items = distinct_observations(12)
    batch = client.post("/recommend/batch", json={"items": items})
    assert batch.status_code == 200
    answers = batch.json()["items"]
    assert len(answers) == len(items)
    for item, answer in zip(items, answers, strict=True):
        single = client.post("/recommend", json=item).json()
        assert single["source"] == "cache"  # the batch stored it
        assert (single["prompt_id"], single["action"]) == (answer["prompt_id"], answer["action"])
    assert len({a["prompt_id"] for a in answers}) == len(items)


def test_batch_and_body_limits(make_client):
    client = make_client(chain="cache,heuristic", max_body_bytes=64 * 1024)
    small = {"env": "highway", "kinematics": [[1, 0, 0, 20, 0]]}  # 1025 of them fit in 64 KiB
    too_many = client.post("/recommend/batch", json={"items": [small] * 1025})
    assert too_many.status_code == 413
    assert "1025 items exceeds the limit of 1024" in too_many.json()["detail"]
    huge = client.post(
        "/recommend", content=b" " * (65 * 1024), headers={"content-type": "application/json"}
    )
    assert huge.status_code == 413 and "exceeds the limit" in huge.json()["detail"]
    assert client.post("/recommend/batch", json={"items": []}).status_code == 422
    assert client.post("/recommend", json=small).status_code == 200  # still answering


@pytest.mark.parametrize(
    ("change", "loc_part"),
    [
        ({"env": "intersection"}, "env"),
        ({"kinematics": [[1.0, 0.0, 0.0, 20.0]]}, "kinematics"),
        ({"kinematics": [[1.0, 0.0, 0.0, 20.0, 0.0]] * 16}, "kinematics"),
        ({"last_action": "HONK"}, "last_action"),
        ({"prompt": "shouty"}, "prompt"),
        ({"lanes_count": 99}, "lanes_count"),
    ],
)
def test_malformed_observation_is_422_naming_the_field(client, change, loc_part):
    response = client.post("/recommend", json={**highway_obs(), **change})
    assert response.status_code == 422
    detail = response.json()["detail"]
    assert any(loc_part in map(str, err["loc"]) for err in detail), detail
    assert client.post("/recommend", json=highway_obs()).status_code == 200


@pytest.mark.parametrize(
    "raw",
    [
        b'{"env": "highway", "kinematics": [[1, NaN, 0, 20, 0]]}',
        b'{"env": "highway", "kinematics": [[1, Infinity, 0, 20, 0]]}',
        b'{"env": "highway", "kinematics": [[1, 0, 0, 20, 0]]',  # truncated JSON
        b"not json at all",
        b'{"env": "highway", "kinematics": [[1, 0, 0, 20, 0]], "ego_lane": 3}',  # y=0 is lane 0
    ],
)
def test_non_finite_and_garbage_bodies_are_422(client, raw):
    response = client.post("/recommend", content=raw, headers={"content-type": "application/json"})
    assert response.status_code == 422, response.text
    assert response.json()["detail"]


def test_prompt_endpoint_matches_recommend(client):
    body = highway_obs(last_action="IDLE", prompt="no_verification")
    prompt = client.post("/prompt", json=body).json()
    assert prompt["variant"] == "no_verification"
    assert prompt["model"] == heuristic_link.MODEL
    assert prompt["user"].rstrip().endswith("Final decision: <final decision>")
    assert "Attention points" not in prompt["user"]
    assert client.post("/recommend", json=body).json()["prompt_id"] == prompt["prompt_id"]
    full = client.post("/prompt", json={**body, "prompt": "full"}).json()
    assert full["prompt_id"] != prompt["prompt_id"]


def test_backend_swap_needs_admin_key(client):
    state = client.get("/backend").json()
    assert state["chain"] == ["cache", "heuristic"]
    assert state["links"]["heuristic"]["available"] is True
    assert state["links"]["claude"]["available"] is False

    new = {"chain": ["heuristic"], "surrogate_min_confidence": 0.8}
    assert client.put("/backend", json=new).status_code == 401
    assert client.put("/backend", json=new, headers={"X-Admin-Key": "nope"}).status_code == 403
    assert client.get("/backend").json()["chain"] == ["cache", "heuristic"]  # unchanged

    swapped = client.put("/backend", json=new, headers=ADMIN)
    assert swapped.status_code == 200
    assert swapped.json()["chain"] == ["heuristic"]
    assert swapped.json()["surrogate_min_confidence"] == 0.8
    body = highway_obs()
    assert client.post("/recommend", json=body).json()["source"] == "heuristic"
    assert client.post("/recommend", json=body).json()["source"] == "heuristic"  # no cache link

    for bad in ({"chain": []}, {"chain": ["cache", "oracle"]}, {"chain": ["heuristic"] * 2}):
        assert client.put("/backend", json=bad, headers=ADMIN).status_code == 422
    assert client.get("/backend").json()["chain"] == ["heuristic"]


def test_admin_endpoints_disabled_without_admin_key(make_client):
    client = make_client(chain="cache,heuristic", admin_key=None)
    response = client.put("/backend", json={"chain": ["heuristic"]}, headers=ADMIN)
    assert response.status_code == 403
    assert "ORACLE_ADMIN_KEY" in response.json()["detail"]


def test_unbuilt_links_fall_through_with_fallback(make_client):
    client = make_client(chain="cache,surrogate,claude,heuristic")
    rec = client.post("/recommend", json=highway_obs()).json()
    assert rec["source"] == "heuristic"
    assert rec["fallback"] is True  # the claude link could not answer
    ready = client.get("/ready").json()
    assert ready["ready"] is True
    assert "ANTHROPIC_API_KEY is not set" in ready["links"]["claude"]["detail"]


def test_nothing_can_answer_is_503_with_retry_after(make_client):
    client = make_client(chain="cache")
    response = client.post("/recommend", json=highway_obs())
    assert response.status_code == 503
    assert int(response.headers["Retry-After"]) >= 1
    assert "cache: miss" in response.json()["detail"]
    client_llm_only = make_client(chain="claude")
    assert client_llm_only.get("/ready").status_code == 503


def test_api_key_guards_everything_but_health(make_client):
    client = make_client(chain="cache,heuristic", api_key="k3y")
    assert client.get("/health").status_code == 200
    for method, path in [
        ("POST", "/recommend"),
        ("POST", "/recommend/batch"),
        ("POST", "/prompt"),
        ("GET", "/backend"),
        ("GET", "/ready"),
        ("GET", "/metrics"),
        ("GET", "/openapi.json"),
        ("GET", "/docs"),
    ]:
        assert client.request(method, path).status_code == 401, path
        assert client.request(method, path, headers={"X-API-Key": "k3y-"}).status_code == 403
    ok = client.post("/recommend", json=highway_obs(), headers={"X-API-Key": "k3y"})
    assert ok.status_code == 200
    both = {"X-API-Key": "k3y", **ADMIN}
    assert client.put("/backend", json={"chain": ["heuristic"]}, headers=both).status_code == 200
    schema = client.get("/openapi.json", headers={"X-API-Key": "k3y"}).json()
    assert schema["components"]["securitySchemes"]["ApiKey"]["name"] == "X-API-Key"
    assert "security" not in schema["paths"]["/health"]["get"]
    assert schema["paths"]["/recommend"]["post"]["security"] == [{"ApiKey": []}]
    for path in ("/backend", "/budget"):  # both keys, not either one
        assert schema["paths"][path]["put"]["security"] == [{"ApiKey": [], "AdminKey": []}], path


def test_metrics_count_sources_and_cache(client):
    body = highway_obs()
    for _ in range(3):
        client.post("/recommend", json=body)
    client.post("/recommend", json={"env": "nope"})
    text = client.get("/metrics").text
    assert 'oracle_answers_total{fallback="false",source="heuristic"} 1.0' in text
    assert 'oracle_answers_total{fallback="false",source="cache"} 2.0' in text
    assert 'oracle_cache_lookups_total{result="hit"} 2.0' in text
    ratio = float(
        next(line for line in text.splitlines() if line.startswith("oracle_cache_hit")).split()[1]
    )
    assert math.isclose(ratio, 2 / 3)
    assert 'oracle_http_requests_total{route="/recommend",status="422"} 1.0' in text
    assert 'oracle_answer_latency_seconds_count{source="cache"} 2.0' in text


def test_roundabout_request(client):
    body = {
        "env": "roundabout",
        "kinematics": [[1.0, 2.0, 50.0, 0.0, -8.0], [1.0, 20.0, -45.0, -6.0, 4.0]],
        "ego_lane": 0,
        "vehicle_lanes": [0, 1],
        "last_action": "FASTER",
    }
    rec = client.post("/recommend", json=body)
    assert rec.status_code == 200
    assert rec.json()["label"] in {"IDLE", "FASTER", "SLOWER", "LANE_LEFT", "LANE_RIGHT"}
    prompt = client.post("/prompt", json=body).json()
    assert "roundabout" in prompt["system"]
    missing = client.post("/recommend", json={k: v for k, v in body.items() if k != "ego_lane"})
    assert missing.status_code == 422


@pytest.mark.parametrize("problem", ["file", "readonly", "corrupt"])
def test_unusable_cache_dir_still_serves(make_client, tmp_path, problem, caplog):
    target = tmp_path / "bad-cache"
    if problem == "file":
        target.write_text("not a directory")
    elif problem == "corrupt":  # the cache's SQLite file overwritten with garbage
        target.mkdir()
        (target / "cache.db").write_bytes(b"\x00garbage, not a database" * 100)
    else:
        target.mkdir()
        target.chmod(0o500)
        probe = target / "probe"
        try:
            probe.write_text("x")
        except OSError:
            pass
        else:  # running as root: permissions do not stop us; use a path under a file instead
            probe.unlink()
            target.chmod(0o700)
            blocker = tmp_path / "blocker"
            blocker.write_text("x")
            target = blocker / "cache"
    client = make_client(chain="cache,heuristic", cache_dir=target)
    links = client.get("/backend").json()["links"]
    assert links["cache"]["available"] is False
    assert "unusable" in links["cache"]["detail"]
    body = highway_obs()
    assert client.post("/recommend", json=body).json()["source"] == "heuristic"
    assert client.post("/recommend", json=body).json()["source"] == "heuristic"


@pytest.mark.slow  # a Python process
def test_service_imports_no_torch_sb3_or_highway_env(tmp_path):
    code = (
        "import sys\n"
        "from fastapi.testclient import TestClient\n"
        "from oracle_service.http.app import create_app\n"
        "from oracle_service.settings import Settings\n"
        f"app = create_app(Settings(cache_dir={str(tmp_path / 'c')!r}))\n"
        "with TestClient(app) as c:\n"
        "    body = {'env': 'highway', 'kinematics': [[1, 0, 0, 20, 0]]}\n"
        "    assert c.post('/recommend', json=body).status_code == 200\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in\n"
        "    {'torch', 'stable_baselines3', 'highway_env', 'gymnasium', 'numpy', 'pandas'})\n"
        "print(json.dumps(heavy))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", "import json\n" + code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_settings_from_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("ORACLE_CHAIN", "cache, heuristic")
    monkeypatch.setenv("ORACLE_CACHE_DIR", str(tmp_path / "x"))
    monkeypatch.setenv("ORACLE_LLM_CONCURRENCY", "3")
    s = Settings()
    assert s.initial_chain == ["cache", "heuristic"]
    assert s.cache_dir == Path(tmp_path / "x")
    assert s.llm_concurrency == 3
    monkeypatch.delenv("ORACLE_CHAIN")
    monkeypatch.setenv("ANTHROPIC_API_KEY", "sk-test")
    assert Settings().initial_chain == ["cache", "surrogate", "claude", "heuristic"]
    monkeypatch.delenv("ANTHROPIC_API_KEY")
    assert Settings().initial_chain == ["cache", "heuristic"]
    monkeypatch.setenv("ORACLE_CHAIN", "cache,gpt")
    with pytest.raises(ValueError, match="unknown link"):
        Settings()


def test_openapi_declares_bodies_and_every_ref_resolves(client):
    schema = client.get("/openapi.json").json()
    body = schema["paths"]["/recommend"]["post"]["requestBody"]["content"]["application/json"]
    assert set(body["schema"]["required"]) == {"env", "kinematics"}
    batch = schema["paths"]["/recommend/batch"]["post"]["requestBody"]["content"]
    assert batch["application/json"]["schema"]["properties"]["items"]["maxItems"] == 1024

    def refs(node):
        if isinstance(node, dict):
            if "$ref" in node:
                yield node["$ref"]
            for value in node.values():
                yield from refs(value)
        elif isinstance(node, list):
            for value in node:
                yield from refs(value)

    components = schema["components"]["schemas"]
    for ref in refs(schema):
        assert ref.startswith("#/components/schemas/") and ref.rsplit("/", 1)[1] in components


def test_one_route_per_operation_and_the_hot_ones_call_their_endpoint(client):
    from fastapi.routing import APIRoute
    from starlette.routing import Match

    from oracle_service.http.routers._route import OracleRoute

    app = client.app
    operations = [
        (method, route.path)
        for route in app.router.routes
        if isinstance(route, APIRoute)
        for method in route.methods
    ]
    assert len(operations) == len(set(operations)), "an operation is registered twice"
    assert all(type(r) is OracleRoute for r in app.router.routes if isinstance(r, APIRoute))
    for path in ("/recommend", "/recommend/batch"):
        # The first route that matches is ours, and it calls the endpoint itself: removing
        # that would silently bring FastAPI's per-request cost back.
        scope = {"type": "http", "path": path, "method": "POST", "root_path": ""}
        first = next(r for r in app.router.routes if r.matches(scope)[0] == Match.FULL)
        assert isinstance(first, OracleRoute) and first.takes_only_the_request
        assert first.get_route_handler() is first.endpoint
    prompt = next(r for r in app.router.routes if getattr(r, "path", None) == "/prompt")
    assert not prompt.takes_only_the_request  # it takes the chain as a dependency
    documented = client.get("/openapi.json").json()["paths"]
    for path in ("/recommend", "/recommend/batch"):
        post = documented[path]["post"]
        assert "requestBody" in post and {"200", "413", "422", "503"} <= set(post["responses"])


def test_an_exception_no_handler_takes_is_a_counted_json_500(make_client, caplog):
    from oracle_service.http.routers._route import OracleRoute

    client = make_client(chain="cache,heuristic")

    async def broken(request: Request) -> None:
        raise RuntimeError("a bug")

    client.app.router.routes.insert(0, OracleRoute("/broken", broken, methods=["GET"]))
    response = client.get("/broken")
    assert response.status_code == 500
    assert response.headers["content-type"] == "application/json"
    assert "log" in response.json()["detail"]
    assert "RuntimeError: a bug" in caplog.text  # the cause, with its traceback, in the log
    text = client.get("/metrics").text
    assert 'oracle_http_requests_total{route="/broken",status="500"} 1.0' in text


def test_a_full_disk_is_507_with_the_reason(make_client):
    from oracle_service.errors import StorageFull
    from oracle_service.http.routers._route import OracleRoute

    client = make_client(chain="cache,heuristic")

    async def full(request: Request) -> None:
        raise StorageFull("the disk under /cache is full: database or disk is full")

    client.app.router.routes.insert(0, OracleRoute("/full", full, methods=["POST"]))
    response = client.post("/full")
    assert response.status_code == 507
    assert "disk is full" in response.json()["detail"]


def test_request_labels_are_route_templates_or_other(client):
    for path in ("/label/abc", "/label/def/results", "/nowhere", "/nowhere/else", "/docs"):
        client.get(path)
    text = client.get("/metrics").text
    assert 'oracle_http_requests_total{route="/label/{job_id}",status="404"} 1.0' in text
    assert 'oracle_http_requests_total{route="/label/{job_id}/results",status="404"} 1.0' in text
    assert 'oracle_http_requests_total{route="other",status="404"} 2.0' in text
    assert 'oracle_http_requests_total{route="/docs",status="200"} 1.0' in text
