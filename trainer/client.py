"""HTTP client of the reward oracle: one URL, or several replicas spread over and failed over.

One persistent :class:`httpx.Client` per URL (a new connection per request costs tens of
milliseconds). Pass ``client=httpx.Client(transport=...)`` (one URL) or ``transport=`` (every
URL) in tests, or base URLs in real use. Transient failures (connection errors, timeouts, 5xx,
503 with ``Retry-After``) are retried with backoff; 4xx answers are the caller's fault and raise
at once with the service's ``detail``. The errors are those of :mod:`trainer.errors`
(:class:`OracleRequestFailed` and its two subclasses).

Several URLs (``"http://a:8000,http://b:8000"``, for replicas on one store without a balancer):
each request goes to the next URL in turn (round robin). A URL that does not answer (connection
error, timeout, 502, 503, 504) is skipped for ``cooldown`` seconds, and the request goes on to
the next URL at once; only when every URL failed does the client wait ``backoff`` and go round
again, up to ``retries`` more rounds. The rule for requests that are not safe to send twice
(``POST /label`` and ``POST /label/{id}/resume``, which start work): they go to another URL, or
again, only when nothing reached the oracle (the connection could not be made) or the oracle
answered 503 (it refused before doing anything); any other failure after the request was sent
raises at once, since the job may have started. ``/recommend``, ``/recommend/batch``,
``/prompt`` (answers are pure functions of the observation), ``GET`` and ``PUT`` are retried
anywhere.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import threading
import time
from collections.abc import Sequence
from typing import Any

import httpx

from trainer.errors import OracleRejected, OracleUnavailable

log = logging.getLogger(__name__)

SAFE_POSTS = frozenset({"/recommend", "/recommend/batch", "/prompt"})  # pure functions: retried
FAILOVER_STATUSES = frozenset({502, 503, 504})  # the URL is skipped for the cool-down after these
# Transport errors before any byte of the request left: safe to send anything elsewhere.
NOT_SENT = (httpx.ConnectError, httpx.ConnectTimeout, httpx.PoolTimeout)


def parse_urls(value: str | Sequence[str]) -> list[str]:
    """The oracle URLs of ``"http://a:8000,http://b:8000"`` (or of a list), trailing ``/``
    dropped; ValueError naming the item that is empty or not an ``http(s)://host`` URL."""
    items = value.split(",") if isinstance(value, str) else list(value)
    shown = value if isinstance(value, str) else ",".join(value)
    if not items:
        raise ValueError("no oracle URL given")
    urls: list[str] = []
    for n, item in enumerate(items, 1):
        text = item.strip()
        where = f"oracle URL {n} of {len(items)} in {shown!r}" if len(items) > 1 else "oracle URL"
        if not text:
            raise ValueError(f"{where} is empty (separate URLs by single commas)")
        try:
            url = httpx.URL(text)
        except (httpx.InvalidURL, TypeError) as exc:
            raise ValueError(f"{where}, {text!r}, is not a URL: {exc}") from None
        if url.scheme not in ("http", "https") or not url.host:
            raise ValueError(f"{where}, {text!r}, is not an http:// or https:// URL with a host")
        urls.append(text.rstrip("/"))
    return urls


def url_list(text: str) -> str:
    """argparse ``type`` of ``--oracle-url``: the URL list checked, as it was given."""
    try:
        return ",".join(parse_urls(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _idempotent(method: str, path: str) -> bool:
    return method != "POST" or path in SAFE_POSTS


class _Endpoint:
    """One oracle URL, its connection pool, and until when it is skipped."""

    def __init__(self, url: str, client: httpx.Client) -> None:
        self.url = url
        self.client = client
        self.skip_until = 0.0  # time.monotonic() before which other URLs go first


MODEL_LOAD_TIMEOUT = 120.0  # [s] a PUT /backend that loads a model file, per attempt


class OracleClient:
    def __init__(
        self,
        base_url: str | Sequence[str] = "http://127.0.0.1:8000",
        *,
        api_key: str | None = None,
        admin_key: str | None = None,
        timeout: float = 5.0,  # [s] per attempt
        retries: int = 2,  # more rounds over the URLs after the first
        backoff: float = 0.2,  # [s] first wait; doubles each retry
        max_retry_after: float = 5.0,  # [s] cap on a server's Retry-After
        cooldown: float = 5.0,  # [s] a URL that failed is skipped for this long
        client: httpx.Client | None = None,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        if cooldown < 0:
            raise ValueError(f"cooldown must be >= 0, got {cooldown}")
        headers = {}
        if api_key:
            headers["X-API-Key"] = api_key
        self._admin_key = admin_key
        self._own_client = client is None
        if client is not None:
            if headers:
                client.headers.update(headers)
            self._endpoints = [_Endpoint(str(client.base_url).rstrip("/"), client)]
        else:
            self._endpoints = [
                _Endpoint(
                    url,
                    httpx.Client(
                        base_url=url, timeout=timeout, headers=headers, transport=transport
                    ),
                )
                for url in parse_urls(base_url)
            ]
        self._lock = threading.Lock()  # the turn and the skips; requests run on several threads
        self._turn = 0
        self.retries = retries
        self.backoff = backoff
        self.max_retry_after = max_retry_after
        self.cooldown = cooldown

    @property
    def urls(self) -> list[str]:
        return [e.url for e in self._endpoints]

    # -- plumbing ---------------------------------------------------------------------------
    def _order(self) -> list[_Endpoint]:
        """Every URL, starting at the next in turn; those in their cool-down last."""
        with self._lock:
            start = self._turn
            self._turn = (self._turn + 1) % len(self._endpoints)
        now = time.monotonic()
        turn = self._endpoints[start:] + self._endpoints[:start]
        return [e for e in turn if e.skip_until <= now] + [e for e in turn if e.skip_until > now]

    def _skip(self, endpoint: _Endpoint, why: str) -> None:
        if len(self._endpoints) > 1:
            log.info("oracle %s failed (%s); skipped for %gs", endpoint.url, why, self.cooldown)
        endpoint.skip_until = time.monotonic() + self.cooldown

    def _request(
        self, method: str, path: str, *, idempotent: bool | None = None, **kwargs: Any
    ) -> httpx.Response:
        idempotent = _idempotent(method, path) if idempotent is None else idempotent
        wait = self.backoff
        errors: dict[str, str] = {}
        tries = 0
        for attempt in range(self.retries + 1):
            for endpoint in self._order():
                tries += 1
                try:
                    response = endpoint.client.request(method, path, **kwargs)
                except httpx.TransportError as exc:
                    why = f"{type(exc).__name__}: {exc}"
                    errors[endpoint.url] = why
                    self._skip(endpoint, why)
                    if not idempotent and not isinstance(exc, NOT_SENT):
                        raise self._not_resent(method, path, endpoint.url, why) from exc
                    continue
                if response.status_code < 400:
                    endpoint.skip_until = 0.0
                    return response
                if response.status_code < 500:
                    raise OracleRejected(response.status_code, _detail(response))
                why = f"HTTP {response.status_code}: {_detail(response)}"
                errors[endpoint.url] = why
                if response.status_code in FAILOVER_STATUSES:
                    self._skip(endpoint, why)
                if not idempotent and response.status_code != 503:
                    raise self._not_resent(method, path, endpoint.url, why)
                retry_after = response.headers.get("Retry-After")
                if retry_after is not None:
                    try:
                        wait = min(float(retry_after), self.max_retry_after)
                    except ValueError:
                        pass
            if attempt < self.retries:
                log.debug("oracle %s %s failed (%s); retry in %.2fs", method, path, errors, wait)
                time.sleep(wait)
                wait *= 2
        if len(self._endpoints) == 1:
            (last,) = errors.values()
            raise OracleUnavailable(f"{method} {path} failed after {tries} tries: {last}")
        each = "; ".join(f"{url}: {why}" for url, why in errors.items())
        raise OracleUnavailable(
            f"{method} {path}: none of the {len(self._endpoints)} oracle URLs answered "
            f"({tries} tries): {each}"
        )

    @staticmethod
    def _not_resent(method: str, path: str, url: str, why: str) -> OracleUnavailable:
        return OracleUnavailable(
            f"{method} {path} reached {url} and failed ({why}); not sent again, since the "
            "oracle may have started on it"
        )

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
        """Whether some URL's ``/ready`` answers 200 (each is asked, in turn, until one does)."""
        for endpoint in self._order():
            try:
                if endpoint.client.get("/ready").status_code == 200:
                    return True
            except httpx.TransportError:
                pass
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
        extra: dict[str, Any] = {}
        if surrogate_path is not None:
            body["surrogate_path"] = surrogate_path
            # The oracle loads and checks the file before it answers: seconds for a forest on
            # a busy machine, past the per-attempt timeout meant for recommendations.
            # Not sent again once it reached the oracle and timed out (the oracle is still
            # loading the file; the same request again would start a second load beside it);
            # sent again when it never got there, or was answered 503 (nothing was loaded).
            extra["timeout"] = httpx.Timeout(MODEL_LOAD_TIMEOUT, connect=5.0)
            extra["idempotent"] = False
        return self._request(
            "PUT", "/backend", json=body, headers=self._admin_headers(), **extra
        ).json()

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

    def wait_ready(
        self, timeout: float = 10.0, process: subprocess.Popen[bytes] | None = None
    ) -> None:
        """Block until ``/ready`` answers 200, or raise :class:`OracleUnavailable` after
        ``timeout`` seconds, or at once when ``process`` (the oracle's, if the caller started
        it) has exited."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.ready():
                return
            if process is not None and process.poll() is not None:
                raise OracleUnavailable(f"the oracle exited with code {process.returncode}")
            time.sleep(0.05)
        raise OracleUnavailable(f"oracle not ready after {timeout:g}s at {', '.join(self.urls)}")

    def close(self) -> None:
        if self._own_client:
            for endpoint in self._endpoints:
                endpoint.client.close()

    def __enter__(self) -> OracleClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _detail(response: httpx.Response) -> Any:
    try:
        return response.json().get("detail", response.text)
    except ValueError:
        return response.text[:500]
