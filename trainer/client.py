"""HTTP client of the reward oracle.

One persistent :class:`httpx.Client` per :class:`OracleClient` (a new connection per request
costs tens of milliseconds). Pass ``transport=httpx.ASGITransport(app)``-style clients in
tests, or a base URL in real use. Transient failures (connection errors, timeouts, 5xx, 503
with ``Retry-After``) are retried with backoff; 4xx answers are the caller's fault and raise
at once with the service's ``detail``. The errors are those of :mod:`trainer.errors`
(:class:`OracleRequestFailed` and its two subclasses).
"""

from __future__ import annotations

import json
import logging
import time
from typing import Any

import httpx

from trainer.errors import OracleRejected, OracleUnavailable

log = logging.getLogger(__name__)


class OracleClient:
    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        *,
        api_key: str | None = None,
        admin_key: str | None = None,
        timeout: float = 5.0,  # [s] per attempt
        retries: int = 2,
        backoff: float = 0.2,  # [s] first wait; doubles each retry
        max_retry_after: float = 5.0,  # [s] cap on a server's Retry-After
        client: httpx.Client | None = None,
    ) -> None:
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        headers = {}
        if api_key:
            headers["X-API-Key"] = api_key
        self._admin_key = admin_key
        self._own_client = client is None
        self._client = client or httpx.Client(base_url=base_url, timeout=timeout, headers=headers)
        if client is not None and headers:
            self._client.headers.update(headers)
        self.retries = retries
        self.backoff = backoff
        self.max_retry_after = max_retry_after

    # -- plumbing ---------------------------------------------------------------------------
    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        wait = self.backoff
        last: str = ""
        for attempt in range(self.retries + 1):
            try:
                response = self._client.request(method, path, **kwargs)
            except httpx.TransportError as exc:
                last = f"{type(exc).__name__}: {exc}"
            else:
                if response.status_code < 400:
                    return response
                if response.status_code < 500:
                    raise OracleRejected(response.status_code, _detail(response))
                last = f"HTTP {response.status_code}: {_detail(response)}"
                retry_after = response.headers.get("Retry-After")
                if retry_after is not None:
                    try:
                        wait = min(float(retry_after), self.max_retry_after)
                    except ValueError:
                        pass
            if attempt < self.retries:
                log.debug("oracle %s %s failed (%s); retry in %.2fs", method, path, last, wait)
                time.sleep(wait)
                wait *= 2
        raise OracleUnavailable(f"{method} {path} failed after {self.retries + 1} tries: {last}")

    # -- endpoints --------------------------------------------------------------------------
    def recommend(self, observation: dict[str, Any]) -> dict[str, Any]:
        return self._request("POST", "/recommend", json=observation).json()

    def recommend_batch(self, observations: list[dict[str, Any]]) -> list[dict[str, Any]]:
        if not observations:
            return []
        body = self._request("POST", "/recommend/batch", json={"items": observations}).json()
        return body["items"]

    def prompt(self, observation: dict[str, Any]) -> dict[str, Any]:
        return self._request("POST", "/prompt", json=observation).json()

    def health(self) -> dict[str, Any]:
        return self._request("GET", "/health").json()

    def ready(self) -> bool:
        try:
            return self._client.get("/ready").status_code == 200
        except httpx.TransportError:
            return False

    def metrics(self) -> str:
        return self._request("GET", "/metrics").text

    def backend(self) -> dict[str, Any]:
        return self._request("GET", "/backend").json()

    def set_backend(
        self,
        chain: list[str],
        surrogate_min_confidence: float | None = None,
        surrogate_path: str | None = None,
        mode: str | None = None,
    ) -> dict[str, Any]:
        """``PUT /backend`` (needs the admin key). ``surrogate_path``: a model file, on the
        oracle's own disk, to load into the ``surrogate`` link first; ``mode``: ``sync`` or
        ``async`` (None keeps the oracle's)."""
        body: dict[str, Any] = {"chain": chain}
        if mode is not None:
            body["mode"] = mode
        if surrogate_min_confidence is not None:
            body["surrogate_min_confidence"] = surrogate_min_confidence
        if surrogate_path is not None:
            body["surrogate_path"] = surrogate_path
        return self._request("PUT", "/backend", json=body, headers=self._admin_headers()).json()

    def budget(self) -> dict[str, Any]:
        """``GET /budget``: the shared LLM budget's limits, spend and calls."""
        return self._request("GET", "/budget").json()

    def set_budget(self, **update: Any) -> dict[str, Any]:
        """``PUT /budget`` (needs the admin key) with any of ``limit_usd``, ``limit_calls``
        (``None``: unlimited) and ``reset``."""
        return self._request("PUT", "/budget", json=update, headers=self._admin_headers()).json()

    def _admin_headers(self) -> dict[str, str]:
        return {"X-Admin-Key": self._admin_key} if self._admin_key else {}

    def label(
        self, items: list[dict[str, Any]], backend: str | None = None, mode: str = "online"
    ) -> dict[str, Any]:
        """``POST /label``: start a persisted labeling job; ``{"job_id", "total"}``."""
        body: dict[str, Any] = {"items": items, "mode": mode}
        if backend is not None:
            body["backend"] = backend
        return self._request("POST", "/label", json=body).json()

    def label_status(self, job_id: str) -> dict[str, Any]:
        return self._request("GET", f"/label/{job_id}").json()

    def label_results(self, job_id: str) -> list[dict[str, Any]]:
        """Every labeled item of a job, ``{"index", "action", "label", "source"}``, by index."""
        text = self._request("GET", f"/label/{job_id}/results").text
        return [json.loads(line) for line in text.splitlines() if line.strip()]

    def wait_ready(self, timeout: float = 10.0) -> None:
        """Block until ``/ready`` answers 200, or raise :class:`OracleUnavailable`."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.ready():
                return
            time.sleep(0.05)
        raise OracleUnavailable(f"oracle not ready after {timeout:g}s")

    def close(self) -> None:
        if self._own_client:
            self._client.close()

    def __enter__(self) -> OracleClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _detail(response: httpx.Response) -> Any:
    try:
        return response.json().get("detail", response.text)
    except ValueError:
        return response.text[:500]
