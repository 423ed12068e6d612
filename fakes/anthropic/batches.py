"""The Message Batches API (``/v1/messages/batches``): create, retrieve, list, cancel, delete,
and the JSONL ``results_url``.

A batch stays ``in_progress`` for ``batch_delay`` seconds and ``batch_pending_polls`` retrieves,
then every item is answered at once as a message (``usage.service_tier == "batch"``), or given
an ``errored`` result by the next entry of ``batch_faults``.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any, cast

from starlette.requests import Request
from starlette.responses import JSONResponse, Response, StreamingResponse

from fakes.anthropic.messages import USAGE_KEYS, AnthropicMessages
from fakes.anthropic.request import InvalidRequest, parse_prompt
from fakes.faults import check_kinds

# How a fault in a batch item shows up: the item's `errored` result carries this error type.
BATCH_FAULT_ERRORS = {
    "429": "rate_limit_error",
    "500": "api_error",
    "503": "api_error",
    "529": "overloaded_error",
    "timeout": "api_error",
    "disconnect": "api_error",
}

CUSTOM_ID = re.compile(r"^[a-zA-Z0-9_-]{1,64}$")
BATCH_PATH = "/v1/messages/batches"


BATCH_PATH = "/v1/messages/batches"


def _rfc3339(ts: float) -> str:
    return datetime.fromtimestamp(ts, UTC).isoformat().replace("+00:00", "Z")


@dataclass
class Batch:
    """A Message Batch and what the fake knows about its progress."""

    id: str
    created_at: float  # [s] wall clock
    requests: list[tuple[str, dict[str, Any]]]
    polls: int = 0  # retrieves seen so far
    status: str = "in_progress"
    ended_at: float | None = None
    results: list[dict[str, Any]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)


class AnthropicBatches(AnthropicMessages):
    """The Message Batches half of :class:`~fakes.anthropic.FakeAnthropic` (see the module
    docstring for ``batch_delay``, ``batch_pending_polls`` and ``batch_faults``)."""

    def __init__(
        self,
        *args: Any,
        batch_delay: float = 0.0,
        batch_pending_polls: int = 0,
        batch_faults: Iterable[str] = (),
        **kwargs: Any,
    ) -> None:
        self._batch_lock = threading.Lock()
        self._batches: dict[str, Batch] = {}
        super().__init__(*args, **kwargs)
        self.batch_delay = batch_delay
        self.batch_pending_polls = batch_pending_polls
        self.batch_faults = batch_faults

    def _reset_counters(self) -> None:
        super()._reset_counters()
        self._batch_requests = 0
        self._batches_created = 0
        self._batch_usage = dict.fromkeys(USAGE_KEYS, 0)

    @property
    def batch_requests(self) -> int:
        """Individual requests received inside Message Batches."""
        with self._lock:
            return self._batch_requests

    @property
    def batches_created(self) -> int:
        with self._lock:
            return self._batches_created

    @property
    def batch_usage(self) -> dict[str, int]:
        """Token totals of succeeded batch items (already part of :attr:`usage`)."""
        with self._lock:
            return dict(self._batch_usage)

    @property
    def batch_faults(self) -> list[str]:
        with self._lock:
            return list(self._batch_faults)

    @batch_faults.setter
    def batch_faults(self, schedule: Iterable[str]) -> None:
        kinds = check_kinds(schedule, "batch fault")
        with self._lock:
            self._batch_faults: deque[str] = deque(kinds)

    def _batch_json(self, batch: Batch) -> dict[str, Any]:
        ended = batch.status == "ended"
        counts = dict.fromkeys(("processing", "succeeded", "errored", "canceled", "expired"), 0)
        if ended:
            counts.update(batch.counts)
        else:
            counts["processing"] = len(batch.requests)
        return {
            "id": batch.id,
            "type": "message_batch",
            "processing_status": batch.status,
            "request_counts": counts,
            "created_at": _rfc3339(batch.created_at),
            "expires_at": _rfc3339(batch.created_at + timedelta(hours=24).total_seconds()),
            "ended_at": _rfc3339(batch.ended_at) if batch.ended_at is not None else None,
            "archived_at": None,
            "cancel_initiated_at": None,
            "results_url": f"{self.url}{BATCH_PATH}/{batch.id}/results" if ended else None,
        }

    def _next_batch_fault(self) -> str:
        with self._lock:
            return self._batch_faults.popleft() if self._batch_faults else "ok"

    def _finish(self, batch: Batch) -> None:
        """Answer every item of ``batch`` and mark it ended (call with the batch lock held)."""
        counts = {"succeeded": 0, "errored": 0, "canceled": 0, "expired": 0}
        for custom_id, params in batch.requests:
            kind = self._next_batch_fault()
            if kind in BATCH_FAULT_ERRORS:
                error_type = BATCH_FAULT_ERRORS[kind]
                result: dict[str, Any] = {
                    "type": "errored",
                    "error": {
                        "type": "error",
                        "error": {"type": error_type, "message": f"injected {kind} fault (fake)"},
                        "request_id": self._next_id("req_fake"),
                    },
                }
                counts["errored"] += 1
            else:
                message = self.message(params, garbage=kind == "garbage", tier="batch")
                result = {"type": "succeeded", "message": message}
                counts["succeeded"] += 1
                self._add_usage(message["usage"])
                with self._lock:
                    for key in USAGE_KEYS:
                        self._batch_usage[key] += int(message["usage"][key])
            batch.results.append({"custom_id": custom_id, "result": result})
        batch.status, batch.ended_at, batch.counts = "ended", time.time(), counts

    def _maybe_finish(self, batch: Batch, *, poll: bool) -> None:
        with self._batch_lock:
            if batch.status != "in_progress":
                return
            if poll:
                batch.polls += 1
            waited = time.time() - batch.created_at >= self.batch_delay
            if waited and batch.polls > self.batch_pending_polls:
                self._finish(batch)

    def _lookup(self, request: Request, batch_id: str) -> Batch | Response:
        """The batch a route names, or the error response (headers refused, unknown id)."""
        rejected = self._check_headers(request)
        if rejected is not None:
            return rejected[1]
        batch = self._batches.get(batch_id)
        if batch is None:
            return self.error_response(404, f"No message batch with id {batch_id!r} (fake)")
        return batch

    async def _create_batch(self, request: Request) -> Response:
        rejected = self._check_headers(request)
        if rejected is not None:
            return rejected[1]
        try:
            body = json.loads(await request.body())
        except ValueError:
            return self.error_response(400, "Request body is not valid JSON")
        requests = body.get("requests") if isinstance(body, dict) else None
        if not isinstance(requests, list) or not requests:
            return self.error_response(400, "requests: at least one request is required")
        seen: set[str] = set()
        items: list[tuple[str, dict[str, Any]]] = []
        for i, item in enumerate(requests):
            custom_id = item.get("custom_id") if isinstance(item, dict) else None
            params = item.get("params") if isinstance(item, dict) else None
            if not isinstance(custom_id, str) or not CUSTOM_ID.match(custom_id):
                msg = f"requests.{i}.custom_id: expected 1-64 of [a-zA-Z0-9_-], got {custom_id!r}"
                return self.error_response(400, msg)
            if custom_id in seen:
                return self.error_response(400, f"requests.{i}.custom_id: duplicate {custom_id!r}")
            seen.add(custom_id)
            try:
                parse_prompt(params)
            except InvalidRequest as exc:
                return self.error_response(400, f"requests.{i}.params.{exc}")
            items.append((custom_id, cast(dict[str, Any], params)))  # parse_prompt checked it
        batch = Batch(id=self._next_id("msgbatch_fake"), created_at=time.time(), requests=items)
        with self._batch_lock:
            self._batches[batch.id] = batch
        with self._lock:
            self._batch_requests += len(items)
            self._batches_created += 1
        return JSONResponse(self._batch_json(batch))

    async def _retrieve_batch(self, request: Request, batch_id: str) -> Response:
        batch = self._lookup(request, batch_id)
        if isinstance(batch, Response):
            return batch
        self._maybe_finish(batch, poll=True)
        return JSONResponse(self._batch_json(batch))

    async def _list_batches(self, request: Request) -> Response:
        rejected = self._check_headers(request)
        if rejected is not None:
            return rejected[1]
        with self._batch_lock:
            batches = sorted(self._batches.values(), key=lambda b: b.created_at, reverse=True)
        data = [self._batch_json(b) for b in batches]
        return JSONResponse(
            {
                "data": data,
                "has_more": False,
                "first_id": data[0]["id"] if data else None,
                "last_id": data[-1]["id"] if data else None,
            }
        )

    async def _cancel_batch(self, request: Request, batch_id: str) -> Response:
        batch = self._lookup(request, batch_id)
        if isinstance(batch, Response):
            return batch
        with self._batch_lock:
            if batch.status == "in_progress":
                batch.results = [
                    {"custom_id": cid, "result": {"type": "canceled"}} for cid, _ in batch.requests
                ]
                batch.counts = {"canceled": len(batch.requests)}
                batch.status, batch.ended_at = "ended", time.time()
        return JSONResponse(self._batch_json(batch))

    async def _delete_batch(self, request: Request, batch_id: str) -> Response:
        batch = self._lookup(request, batch_id)
        if isinstance(batch, Response):
            return batch
        if batch.status != "ended":
            return self.error_response(400, f"Batch {batch_id} is still in progress; cancel it")
        with self._batch_lock:
            del self._batches[batch_id]
        return JSONResponse({"id": batch_id, "type": "message_batch_deleted"})

    async def _batch_results(self, request: Request, batch_id: str) -> Response:
        batch = self._lookup(request, batch_id)
        if isinstance(batch, Response):
            return batch
        self._maybe_finish(batch, poll=False)
        if batch.status != "ended":
            return self.error_response(400, f"Batch {batch_id} has not finished processing")
        lines = [json.dumps(r) + "\n" for r in batch.results]

        def stream() -> Iterator[bytes]:
            for line in lines:  # one chunk per line, as a JSONL download streams
                yield line.encode()

        return StreamingResponse(stream(), media_type="application/binary")
