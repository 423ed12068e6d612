"""The oracle HTTP client against an in-process transport (httpx.MockTransport)."""

from __future__ import annotations

import httpx
import pytest

from trainer.client import OracleClient
from trainer.errors import OracleRejected, OracleUnavailable

REC = {
    "action": 1, "label": "IDLE", "source": "heuristic", "confidence": 1.0,
    "prompt_id": "sha256:x", "latency_ms": 0.1, "rationale": None, "fallback": False,
}  # fmt: skip


def client_with(handler, **kw):
    http = httpx.Client(base_url="http://oracle", transport=httpx.MockTransport(handler))
    return OracleClient(client=http, backoff=0.0, **kw)


def test_api_key_header_and_single_call():
    seen = []

    def handler(request):
        seen.append(request)
        return httpx.Response(200, json=REC)

    with client_with(handler, api_key="k") as oracle:
        assert oracle.recommend({"env": "highway"})["label"] == "IDLE"
    assert seen[0].headers["X-API-Key"] == "k"
    assert seen[0].url.path == "/recommend"


def test_batch_returns_items_in_order():
    def handler(request):
        items = __import__("json").loads(request.content)["items"]
        return httpx.Response(
            200, json={"items": [{**REC, "action": i} for i in range(len(items))]}
        )

    with client_with(handler) as oracle:
        assert [r["action"] for r in oracle.recommend_batch([{}, {}, {}])] == [0, 1, 2]
        assert oracle.recommend_batch([]) == []


def test_retries_transient_failures_then_succeeds():
    calls = []

    def handler(request):
        calls.append(1)
        if len(calls) == 1:
            raise httpx.ConnectError("refused")
        if len(calls) == 2:
            return httpx.Response(503, json={"detail": "busy"}, headers={"Retry-After": "0"})
        return httpx.Response(200, json=REC)

    with client_with(handler, retries=2) as oracle:
        assert oracle.recommend({})["source"] == "heuristic"
    assert len(calls) == 3


def test_gives_up_after_retries():
    def handler(request):
        return httpx.Response(500, text="boom")

    with (
        client_with(handler, retries=1) as oracle,
        pytest.raises(OracleUnavailable, match="2 tries"),
    ):
        oracle.recommend({})


def test_4xx_raise_at_once_with_the_detail():
    calls = []

    def handler(request):
        calls.append(1)
        return httpx.Response(422, json={"detail": [{"loc": ["body", "env"], "msg": "bad env"}]})

    with client_with(handler, retries=3) as oracle, pytest.raises(OracleRejected) as info:
        oracle.recommend({})
    assert info.value.status == 422 and "bad env" in str(info.value)
    assert len(calls) == 1


def test_negative_retries_rejected():
    with pytest.raises(ValueError, match="retries must be >= 0"):
        OracleClient(retries=-1)


def test_budget_read_and_set_with_the_admin_key():
    seen = []

    def handler(request):
        seen.append(request)
        return httpx.Response(200, json={"limit_calls": 7, "calls": 3})

    with client_with(handler, admin_key="adm") as oracle:
        assert oracle.budget()["calls"] == 3
        assert oracle.set_budget(limit_calls=7)["limit_calls"] == 7
    assert [(r.method, r.url.path) for r in seen] == [("GET", "/budget"), ("PUT", "/budget")]
    assert "X-Admin-Key" not in seen[0].headers and seen[1].headers["X-Admin-Key"] == "adm"
    assert __import__("json").loads(seen[1].content) == {"limit_calls": 7}


def test_a_put_backend_that_loads_a_model_waits_longer_than_a_recommendation():
    """Loading a forest takes the oracle seconds on a busy machine: the PUT that names a model
    file gets MODEL_LOAD_TIMEOUT per attempt, a plain chain change the client's own timeout."""
    from trainer.client import MODEL_LOAD_TIMEOUT

    seen = []

    def handler(request):
        seen.append(request.extensions["timeout"]["read"])
        return httpx.Response(200, json={"chain": ["heuristic"]})

    http = httpx.Client(
        base_url="http://oracle", transport=httpx.MockTransport(handler), timeout=5.0
    )
    with OracleClient(client=http, admin_key="a") as oracle:
        oracle.set_backend(["surrogate", "heuristic"], surrogate_path="/m.skops")
        oracle.set_backend(["heuristic"])
    assert seen == [MODEL_LOAD_TIMEOUT, 5.0]


def test_a_put_backend_that_loads_a_model_is_not_sent_again_after_a_timeout():
    """The oracle is still loading the file: a second PUT would start a second load."""
    calls = []

    def handler(request):
        calls.append(request.url.path)
        raise httpx.ReadTimeout("still loading", request=request)

    with client_with(handler, admin_key="a", retries=2) as oracle:
        with pytest.raises(OracleUnavailable, match="not sent again"):
            oracle.set_backend(["surrogate"], surrogate_path="/m.skops")
        assert calls == ["/backend"]
        with pytest.raises(OracleUnavailable):
            oracle.set_backend(["heuristic"])  # a plain chain change is retried as before
        assert calls == ["/backend"] * 4
