"""The real service (``python -m oracle_service`` under uvicorn) over HTTP on loopback."""

from __future__ import annotations

import concurrent.futures
from pathlib import Path

import httpx
import pytest

from oracle_service.contract.schemas import Observation
from oracle_service.domain.heuristic.safety import unsafe_actions
from oracle_service.domain.scene import analyse
from tests.conftest import distinct_observations, highway_obs
from tests.helpers.waits import wait_for

pytestmark = pytest.mark.integration

ADMIN = "integration-admin"


def test_start_answer_restart_keeps_the_cache(oracle_server):
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    bodies = distinct_observations(5)
    with httpx.Client(base_url=server.url) as http:
        assert http.get("/health").json()["status"] == "ok"
        first = [http.post("/recommend", json=b).json() for b in bodies]
        assert {r["source"] for r in first} == {"heuristic"}
    server.stop()

    restarted = oracle_server(ORACLE_CHAIN="cache,heuristic")  # same cache directory
    with httpx.Client(base_url=restarted.url) as http:
        again = [http.post("/recommend", json=b).json() for b in bodies]
    assert {r["source"] for r in again} == {"cache"}
    assert [(r["action"], r["prompt_id"]) for r in again] == [
        (r["action"], r["prompt_id"]) for r in first
    ]


def test_every_answer_names_its_unsafe_actions(oracle_server):
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    critical = highway_obs(others=[[1.0, 15.0, 0.0, -10.0, 0.0]])  # TTC 1 s
    expected = unsafe_actions(analyse(Observation(**critical)))
    assert len(expected) == 4
    with httpx.Client(base_url=server.url) as http:
        first = http.post("/recommend", json=critical).json()
        again = http.post("/recommend", json=critical).json()
        items = [critical, highway_obs(others=[])]
        batch = http.post("/recommend/batch", json={"items": items}).json()["items"]
    assert (first["source"], again["source"], batch[0]["source"]) == ("heuristic", "cache", "cache")
    assert first["unsafe"] == again["unsafe"] == batch[0]["unsafe"] == expected
    assert batch[1]["unsafe"] == []


def test_two_processes_share_one_cache(oracle_server, tmp_path):
    a = oracle_server(ORACLE_CHAIN="cache,heuristic")
    b = oracle_server(ORACLE_CHAIN="cache,heuristic")
    bodies = distinct_observations(4)
    with httpx.Client(base_url=a.url) as ha, httpx.Client(base_url=b.url) as hb:
        assert {ha.post("/recommend", json=x).json()["source"] for x in bodies} == {"heuristic"}
        # A heuristic answer reaches the cache directory a moment after it is given (the
        # cache's writes are deferred): b, asked before, would answer it itself.
        wait_for(lambda: stored(tmp_path / "cache") == 4, what="a's answers on disk", timeout=30)
        assert {hb.post("/recommend", json=x).json()["source"] for x in bodies} == {"cache"}


def stored(directory: Path) -> int:
    """The answers in the cache directory's diskcache (its probe key left out)."""
    import diskcache

    with diskcache.Cache(str(directory)) as disk:
        return max(len(disk) - 1, 0)


def test_concurrent_clients_and_batch(oracle_server):
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    bodies = distinct_observations(40)

    def ask(body):
        with httpx.Client(base_url=server.url, timeout=10) as http:
            return http.post("/recommend", json=body).json()

    with concurrent.futures.ThreadPoolExecutor(8) as pool:
        singles = list(pool.map(ask, bodies))
    assert all(r["label"] for r in singles)
    with httpx.Client(base_url=server.url, timeout=10) as http:
        batch = http.post("/recommend/batch", json={"items": bodies}).json()["items"]
    assert [r["prompt_id"] for r in batch] == [r["prompt_id"] for r in singles]
    assert {r["source"] for r in batch} == {"cache"}


def test_swap_chain_and_keys_over_http(oracle_server):
    server = oracle_server(
        ORACLE_CHAIN="cache,heuristic", ORACLE_ADMIN_KEY=ADMIN, ORACLE_API_KEY="user-key"
    )
    user = {"X-API-Key": "user-key"}
    with httpx.Client(base_url=server.url) as http:
        assert http.get("/health").status_code == 200
        assert http.post("/recommend", json=highway_obs()).status_code == 401
        assert (
            http.post("/recommend", json=highway_obs(), headers={"X-API-Key": "x"}).status_code
            == 403
        )
        body = highway_obs(last_action="SLOWER")
        assert http.post("/recommend", json=body, headers=user).json()["source"] == "heuristic"

        new_chain = {"chain": ["heuristic"]}
        assert http.put("/backend", json=new_chain, headers=user).status_code == 401
        wrong = {**user, "X-Admin-Key": ADMIN + "x"}
        assert http.put("/backend", json=new_chain, headers=wrong).status_code == 403
        good = {**user, "X-Admin-Key": ADMIN}
        assert http.put("/backend", json=new_chain, headers=good).json()["chain"] == ["heuristic"]
        # The cache link is out of the chain now: the repeat is answered by the heuristic.
        assert http.post("/recommend", json=body, headers=user).json()["source"] == "heuristic"
        back = {"chain": ["cache", "heuristic"]}
        assert http.put("/backend", json=back, headers=good).status_code == 200
        assert http.post("/recommend", json=body, headers=user).json()["source"] == "cache"


def test_bad_inputs_get_their_codes_and_the_server_keeps_answering(oracle_server):
    server = oracle_server(ORACLE_CHAIN="cache,heuristic", ORACLE_MAX_BODY_BYTES="100000")
    json_headers = {"content-type": "application/json"}
    nan = b'{"env": "highway", "kinematics": [[1, NaN, 0, 1, 0]]}'
    tiny = {"env": "highway", "kinematics": [[1, 0, 0, 1, 0]]}
    cases = [
        ("POST", "/recommend", {"json": {"env": "highway"}}, 422),
        ("POST", "/recommend", {"content": nan, "headers": json_headers}, 422),
        ("POST", "/recommend", {"content": b"{", "headers": json_headers}, 422),
        ("POST", "/recommend", {"content": b"[" * 200_000, "headers": json_headers}, 413),
        ("POST", "/recommend/batch", {"json": {"items": [tiny] * 1025}}, 413),
        ("PUT", "/backend", {"json": {"chain": ["heuristic"]}}, 403),  # no admin key configured
        ("GET", "/nowhere", {}, 404),
        ("DELETE", "/recommend", {}, 405),
    ]  # fmt: skip
    with httpx.Client(base_url=server.url) as http:
        for method, path, kwargs, status in cases:
            response = http.request(method, path, **kwargs)
            assert response.status_code == status, (method, path, response.text[:200])
            assert http.post("/recommend", json=highway_obs()).status_code == 200
        metrics = http.get("/metrics").text
    assert 'oracle_http_requests_total{route="/recommend",status="413"} 1.0' in metrics
    assert 'oracle_http_requests_total{route="/recommend/batch",status="413"} 1.0' in metrics


def test_invalid_settings_exit_with_a_clear_message(oracle_server):
    with pytest.raises(RuntimeError, match="ORACLE_CHAIN names unknown link"):
        oracle_server(ORACLE_CHAIN="cache,gpt4")
