"""``ORACLE_TELEMETRY``: FastAPI's own OpenTelemetry hooks, off unless asked. With them on (the
framework's default), every request looks up the process's global tracer provider before any
of the oracle's middleware runs; off, no request does."""

from __future__ import annotations

import pytest
from opentelemetry import trace

from tests.helpers.app import sync_app


@pytest.fixture
def lookups(monkeypatch) -> list[int]:
    calls: list[int] = []
    real = trace.get_tracer_provider

    def counting():
        calls.append(1)
        return real()

    monkeypatch.setattr(trace, "get_tracer_provider", counting)
    return calls


def ask_health(tmp_path, times: int, **settings) -> None:
    with sync_app(tmp_path, chain="heuristic", **settings) as client:
        for _ in range(times):
            assert client.get("/health").status_code == 200


def test_no_request_looks_for_opentelemetry_by_default(tmp_path, lookups):
    ask_health(tmp_path, 5)
    assert lookups == []


def test_oracle_telemetry_on_gives_fastapi_its_default_hooks(tmp_path, lookups):
    ask_health(tmp_path, 5, telemetry=True)
    assert len(lookups) >= 5  # one look (at least) per request, as FastAPI does by default
