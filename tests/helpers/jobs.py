"""A ``/label`` job seen from outside: :func:`wait_done` polls ``GET /label/{id}`` until its state
is no longer ``running`` and gives its last status (on every poll ``done`` may only grow);
:func:`results` reads its NDJSON lines. The same rules for a real server (sync: a client, a
base URL, or the replicas in turn) and for the app in-process (async, ``tests.helpers.app``).

A base URL is asked through one client for the whole wait, not ``httpx.get`` at every poll
(which builds a client, its SSL context included: ~30 ms of CPU a poll against ~2 ms)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import Iterator, Sequence
from typing import Any, Protocol

import httpx

__all__ = ["results", "results_async", "submit", "wait_done", "wait_done_async"]


class Client(Protocol):
    """A client with its base URL: ``httpx.Client``, or Starlette's ``TestClient`` (whose
    ``httpx`` may be another copy of it)."""

    def get(self, url: str) -> Any: ...


#: A server to ask: a client, or the base URL itself.
Target = Client | str


@contextlib.contextmanager
def _clients(targets: Sequence[Target]) -> Iterator[list[Client]]:
    """The targets as clients: a base URL gets one of its own, closed after."""
    with contextlib.ExitStack() as stack:
        yield [
            stack.enter_context(httpx.Client(base_url=t, timeout=30)) if isinstance(t, str) else t
            for t in targets
        ]


class _Watch:
    """One job's polls: whether it ended, checked to progress monotonically, with a deadline."""

    def __init__(self, job_id: str, timeout: float) -> None:
        self.job_id = job_id
        self.timeout = timeout
        self.deadline = time.monotonic() + timeout
        self.done = 0
        self.status: dict[str, Any] = {}

    def ended(self, response: Any) -> bool:
        assert response.status_code == 200, f"GET /label/{self.job_id}: {response.text}"
        status = response.json()
        assert status["done"] >= self.done, f"job {self.job_id}: done went down: {status}"
        self.done, self.status = status["done"], status
        if status["state"] != "running":
            return True
        assert time.monotonic() < self.deadline, (
            f"job {self.job_id} still running after {self.timeout:g}s: {status}"
        )
        return False


def wait_done(
    http: Target | Sequence[Target], job_id: str, timeout: float = 120.0, poll: float = 0.05
) -> dict[str, Any]:
    """The status of job ``job_id`` once it has ended, asking ``http`` (or each of several: the
    replicas, in turn) every ``poll`` seconds; AssertionError after ``timeout`` seconds."""
    targets: list[Target] = (
        [http] if isinstance(http, str) or not isinstance(http, Sequence) else list(http)
    )
    watch = _Watch(job_id, timeout)
    with _clients(targets) as clients:
        while True:
            for client in clients:
                if watch.ended(client.get(f"/label/{job_id}")):
                    return watch.status
            time.sleep(poll)


async def wait_done_async(
    http: httpx.AsyncClient, job_id: str, timeout: float = 30.0, poll: float = 0.05
) -> dict[str, Any]:
    """:func:`wait_done` for the app in-process."""
    watch = _Watch(job_id, timeout)
    while not watch.ended(await http.get(f"/label/{job_id}")):
        await asyncio.sleep(poll)
    return watch.status


def _lines(response: Any) -> list[dict[str, Any]]:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("application/x-ndjson")
    return [json.loads(line) for line in response.text.splitlines()]


def results(http: Target, job_id: str) -> list[dict[str, Any]]:
    """``GET /label/{id}/results``, one dict a line."""
    with _clients([http]) as (client,):
        return _lines(client.get(f"/label/{job_id}/results"))


async def results_async(http: httpx.AsyncClient, job_id: str) -> list[dict[str, Any]]:
    """:func:`results` for the app in-process."""
    return _lines(await http.get(f"/label/{job_id}/results"))


def submit(http: httpx.Client, items: list[dict[str, Any]], backend: str = "heuristic") -> str:
    """``POST /label`` of ``items``: the new job's id (a 202 or AssertionError)."""
    response = http.post("/label", json={"items": items, "backend": backend})
    assert response.status_code == 202, response.text
    return str(response.json()["job_id"])
