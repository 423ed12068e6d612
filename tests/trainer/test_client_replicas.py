"""``OracleClient`` with several oracle URLs: spread, fail over, cool-down, and the rule for
``POST /label``. Against three real oracle processes on loopback (one cache directory), and, for
the failures a real server cannot be made to give on cue, httpx's MockTransport."""

from __future__ import annotations

import logging
import re
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

from tests.conftest import OracleProcess, distinct_observations
from trainer.client import OracleClient, parse_urls
from trainer.errors import OracleUnavailable

pytestmark = pytest.mark.slow  # oracle processes

REC = {
    "action": 1, "label": "IDLE", "source": "heuristic", "confidence": 1.0,
    "prompt_id": "sha256:x", "latency_ms": 0.1, "rationale": None, "fallback": False,
}  # fmt: skip


def served(url: str, route: str) -> int:
    text = httpx.get(url + "/metrics", timeout=10).text
    pattern = rf'^oracle_http_requests_total\{{route="{re.escape(route)}",status="\d+"\}} (\S+)$'
    return sum(int(float(n)) for n in re.findall(pattern, text, re.M))


@pytest.fixture
def three(oracle_server: Callable[..., OracleProcess]) -> list[OracleProcess]:
    with ThreadPoolExecutor(3) as pool:
        return list(pool.map(lambda _: oracle_server(ORACLE_CHAIN="cache,heuristic"), range(3)))


def test_calls_spread_and_survive_a_killed_replica(three, caplog) -> None:
    urls = ",".join(r.url for r in three)
    bodies = distinct_observations(12)
    batches = [bodies[i % 12 : i % 12 + 4] for i in range(0, 24, 4)]  # six calls, each twice
    with OracleClient(urls, timeout=10, retries=0, cooldown=600) as client:
        assert client.urls == [r.url for r in three]
        client.wait_ready()
        before = [served(r.url, "/recommend/batch") for r in three]
        first = [client.recommend_batch(batch) for batch in batches]
        gained = [served(r.url, "/recommend/batch") - b for r, b in zip(three, before, strict=True)]
        assert gained == [2, 2, 2], gained  # round robin: every replica in turn
        three[1].stop(sig="kill")
        with caplog.at_level(logging.INFO, logger="trainer.client"):
            # What a training run asks, step after step, with one replica gone.
            again = [client.recommend_batch(batch) for batch in batches]
            singles = [client.recommend(b)["action"] for b in bodies]
            prompts = {client.prompt(b)["prompt_id"] for b in bodies}
            job = client.label(bodies[:3])
        assert [[r["action"] for r in batch] for batch in again] == [
            [r["action"] for r in batch] for batch in first
        ]  # answers are pure functions of the observation, whichever replica gives them
        assert singles == [r["action"] for batch in first[:3] for r in batch]
        assert len(prompts) == 12 and job["total"] == 3
        skips = [r.message for r in caplog.records if "skipped for" in r.message]
        # One refused connection, then the dead URL waits out its cool-down behind the others.
        assert len(skips) == 1 and three[1].url in skips[0], skips
        for survivor in (three[0], three[2]):
            assert served(survivor.url, "/recommend") > 0
        three[0].stop(sig="kill")
        three[2].stop(sig="kill")
        with pytest.raises(OracleUnavailable) as info:
            client.recommend(bodies[0])
    message = str(info.value)
    assert "none of the 3 oracle URLs answered" in message
    assert all(r.url in message for r in three), message


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("", "oracle URL is empty"),
        ("http://a:1,,http://b:2", "oracle URL 2 of 3 in 'http://a:1,,http://b:2' is empty"),
        ("http://a:1,", "oracle URL 2 of 2 in 'http://a:1,' is empty"),
        ("ftp://a:1", "'ftp://a:1', is not an http:// or https:// URL with a host"),
        ("http://a:1,localhost:8000", "'localhost:8000', is not an http:// or https:// URL"),
        ("http://", "'http://', is not an http:// or https:// URL with a host"),
    ],
)
def test_a_bad_url_list_is_refused_naming_the_item(value, message) -> None:
    with pytest.raises(ValueError) as info:
        OracleClient(value)
    assert message in str(info.value)
    with pytest.raises(ValueError):
        parse_urls(value)


def test_urls_are_trimmed_and_lists_accepted() -> None:
    assert parse_urls(" http://a:1/ , https://b") == ["http://a:1", "https://b"]
    assert parse_urls(["http://a:1"]) == ["http://a:1"]


def mock(handler: Callable[[httpx.Request], httpx.Response], urls: str, **kw) -> OracleClient:
    return OracleClient(urls, transport=httpx.MockTransport(handler), backoff=0.0, **kw)


def test_label_is_not_sent_again_once_it_reached_an_oracle() -> None:
    seen: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.url.host)
        if request.url.host == "a":
            raise httpx.ReadError("connection reset after the body was sent")
        return httpx.Response(202, json={"job_id": "j", "total": 1})

    with mock(handler, "http://a,http://b", retries=2) as client:
        with pytest.raises(OracleUnavailable, match="not sent again"):
            client.label([{}])
    assert seen == ["a"]  # b never saw it: the job may exist on a


def test_label_fails_over_when_nothing_was_sent_or_the_oracle_said_503() -> None:
    seen: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.url.host)
        if request.url.host == "a":
            raise httpx.ConnectError("refused")
        if request.url.host == "b":
            return httpx.Response(503, json={"detail": "no usable cache directory"})
        return httpx.Response(202, json={"job_id": "j", "total": 1})

    with mock(handler, "http://a,http://b,http://c", retries=0) as client:
        assert client.label([{}])["job_id"] == "j"
    assert seen == ["a", "b", "c"]


def test_failed_urls_wait_out_their_cool_down_and_come_back() -> None:
    seen: list[str] = []
    down = {"a"}

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.url.host)
        if request.url.host in down:
            return httpx.Response(502, json={"detail": "no oracle replica answered (balancer)"})
        return httpx.Response(200, json=REC)

    with mock(handler, "http://a,http://b", retries=0, cooldown=0.0) as client:
        for _ in range(4):
            client.recommend({})
    assert seen.count("a") == 2 and seen.count("b") == 4  # a tried in its turn, every time
    seen.clear()
    with mock(handler, "http://a,http://b", retries=0, cooldown=600.0) as client:
        for _ in range(4):
            client.recommend({})
        assert seen == ["a", "b", "b", "b", "b"]  # a skipped after its 502
        down.clear()
        client._endpoints[0].skip_until = 0.0  # as when its cool-down is over
        client.recommend({})
        client.recommend({})
    assert seen[-2:] == ["a", "b"]  # back in its turn


def test_rounds_over_every_url_then_an_error_naming_each() -> None:
    seen: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.url.host)
        if request.url.host == "a":
            raise httpx.ConnectError("refused")
        return httpx.Response(500, text="boom")

    with mock(handler, "http://a,http://b", retries=1) as client:
        with pytest.raises(OracleUnavailable) as info:
            client.prompt({})
    assert sorted(seen) == ["a", "a", "b", "b"]  # two rounds over both
    message = str(info.value)
    assert "http://a: ConnectError: refused" in message and "http://b: HTTP 500: boom" in message
