"""Schema-driven fuzzing: schemathesis against the live service's own OpenAPI schema.

Every operation, on two real servers over loopback: one without keys, one with ``ORACLE_API_KEY``
and ``ORACLE_ADMIN_KEY`` (the fuzzer sends the keys, and also drops them, since the schema
declares the scheme). Checks: no server error (a documented 503 — "no link of the chain could
answer", which a fuzzed ``PUT /backend`` can make true — is allowed), every status code
documented, every response matching its schema and content type.

CI runs ``FUZZ_EXAMPLES`` (default 25) examples per operation; ``make fuzz`` runs 500.
"""

from __future__ import annotations

import os
from typing import Any

import httpx
import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from schemathesis import checks  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.integration]  # an oracle process to fuzz
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "25"))
KEYS = {"X-API-Key": "fuzz-api-key", "X-Admin-Key": "fuzz-admin-key"}


def no_undocumented_server_error(ctx: Any, response: Any, case: Any) -> bool | None:
    status = response.status_code
    if status >= 500:
        documented = case.operation.definition.raw.get("responses", {})
        if not (status == 503 and "503" in documented):
            raise AssertionError(f"server error {status}: {response.text[:300]}")
    return None


CHECKS = [
    no_undocumented_server_error,
    checks.status_code_conformance,
    checks.response_schema_conformance,
    checks.content_type_conformance,
]


@pytest.fixture(scope="module")
def open_server(tmp_path_factory):
    from tests.conftest import OracleProcess

    cache = tmp_path_factory.mktemp("fuzz-open")
    server = OracleProcess({"ORACLE_CACHE_DIR": str(cache)}, cache / "oracle.log").start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def keyed_server(tmp_path_factory):
    from tests.conftest import OracleProcess

    cache = tmp_path_factory.mktemp("fuzz-keyed")
    env = {
        "ORACLE_CACHE_DIR": str(cache),
        "ORACLE_API_KEY": KEYS["X-API-Key"],
        "ORACLE_ADMIN_KEY": KEYS["X-Admin-Key"],
    }
    server = OracleProcess(env, cache / "oracle.log").start()
    yield server
    server.stop()


FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))


def fuzz(url: str, headers: dict[str, str]) -> list[str]:
    """Run every operation of the server's schema; return the operations covered."""
    schema = schemathesis.openapi.from_url(url + "/openapi.json", headers=dict(headers))
    covered = []
    for result in schema.get_all_operations():
        operation = result.ok()

        @FUZZ
        @given(case=operation.as_strategy())
        def run(case: Any) -> None:
            case.call_and_validate(base_url=url, headers=dict(headers), checks=CHECKS)

        run()
        covered.append(f"{operation.method.upper()} {operation.path}")
    return covered


def requests_served(url: str, headers: dict[str, str]) -> float:
    text = httpx.get(url + "/metrics", headers=headers).text
    return sum(
        float(line.rsplit(" ", 1)[1])
        for line in text.splitlines()
        if line.startswith("oracle_http_requests_total{")
    )


def test_without_keys(open_server) -> None:
    covered = fuzz(open_server.url, {})
    assert {"POST /recommend", "POST /recommend/batch", "PUT /backend", "POST /label"} <= set(
        covered
    )
    assert requests_served(open_server.url, {}) > 5 * len(covered)  # it really asked


def test_with_keys(keyed_server) -> None:
    covered = fuzz(keyed_server.url, KEYS)
    assert len(covered) >= 12
    assert requests_served(keyed_server.url, KEYS) > 5 * len(covered)
