"""A fake Anthropic API on loopback that the official ``anthropic`` SDK talks to unmodified.

It speaks the Messages API (``POST /v1/messages``) and the Message Batches API
(``/v1/messages/batches``: create, retrieve, list, cancel, delete, and the JSONL ``results_url``)
with the real request checks, response shapes, error bodies and headers, so a client under test
runs its real retry, timeout and parsing code::

    import anthropic
    from fakes import FakeAnthropic

    def test_backend_retries_rate_limits():
        with FakeAnthropic(answer="Gap is large.\\nFinal decision: FASTER", faults=["429"]) as fake:
            client = anthropic.Anthropic(api_key="test", base_url=fake.url, max_retries=1)
            msg = client.messages.create(model="claude-x", max_tokens=64,
                                         messages=[{"role": "user", "content": "scene"}])
            assert msg.content[0].text.endswith("FASTER")
            assert fake.calls == 2 and fake.ok_calls == 1

Pass ``base_url=fake.url`` (``http://127.0.0.1:<port>``, no ``/v1``: the SDK adds it). The
``fake_anthropic`` fixture in :mod:`tests.fakes.fixtures` yields a running instance.

What the fake simulates, and how:

* Tokens are ``ceil(chars / 4)`` per text segment (a system block, a text block of a message,
  a string message, the JSON of the tool list or of a non-text block); the answer is cut at
  ``4 * max_tokens`` characters (``stop_reason="max_tokens"``) or before the first
  ``stop_sequences`` hit (``"stop_sequence"``).
* Prompt caching: the prefix up to and including the last block marked
  ``cache_control: {"type": "ephemeral"}`` (in tools → system → messages order; a top-level
  ``cache_control`` marks the last block) counts as ``cache_creation_input_tokens`` the first time
  the fake sees it for that model and as ``cache_read_input_tokens`` afterwards; only the rest
  counts as ``input_tokens``. Entries never expire; prefixes under ``min_cache_tokens`` are not
  cached, like the real minimum cacheable length.
* ``answer(system_text, user_text)`` gets the system blocks joined by newlines and the text of
  the *last* user message.
* Streaming (``stream: true``) is refused with a 400: the fake answers whole messages only.
* Authentication: this SDK version sends ``api_key`` as ``Authorization: Bearer <key>``; older
  ones and raw HTTP callers send ``x-api-key``. Either is accepted; neither gives a 401
  ``authentication_error``. The ``anthropic-version`` header is required (400 otherwise).
"""

from __future__ import annotations

from fastapi import FastAPI
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import Request
from starlette.responses import Response

from fakes.anthropic.batches import BATCH_PATH, AnthropicBatches


class FakeAnthropic(AnthropicBatches):
    """A fake Anthropic API. See the module docstring for the simulated behaviour.

    Arguments beyond :class:`~fakes.server.FakeLLMServer`'s (``answer``, ``latency``,
    ``faults``, ``fault_rate``, ``fault_kinds``, ``seed``, ``hang``, ``retry_after``,
    ``should_retry``, ``api_key``, ``garbage``):

    * ``batch_delay``: [s] a batch stays ``in_progress`` at least this long after creation.
    * ``batch_pending_polls``: retrieves that still report ``in_progress`` (0: the first
      retrieve, including the one inside ``batches.results()``, sees it ended).
    * ``batch_faults``: schedule of fault names consumed one per batch item, in request order;
      ``"ok"``/``"garbage"`` succeed, the others give the item an ``errored`` result.
    * ``min_cache_tokens``: prefixes shorter than this are not cached.

    Counters besides the base ones: ``batch_requests`` (items received in batches),
    ``batches_created``, ``batch_usage`` (token totals of succeeded batch items, also included in
    ``usage``). Batch messages carry ``usage.service_tier == "batch"`` so a caller can price them
    at the batch discount.
    """

    def _build_app(self) -> FastAPI:
        app = FastAPI(title="fake anthropic", lifespan=self._lifespan, openapi_url=None)
        app.add_api_route("/v1/messages", self._handle_completion, methods=["POST"])
        app.add_api_route(BATCH_PATH, self._create_batch, methods=["POST"])
        app.add_api_route(BATCH_PATH, self._list_batches, methods=["GET"])
        app.add_api_route(BATCH_PATH + "/{batch_id}", self._retrieve_batch, methods=["GET"])
        app.add_api_route(BATCH_PATH + "/{batch_id}", self._delete_batch, methods=["DELETE"])
        app.add_api_route(BATCH_PATH + "/{batch_id}/cancel", self._cancel_batch, methods=["POST"])
        app.add_api_route(BATCH_PATH + "/{batch_id}/results", self._batch_results, methods=["GET"])

        async def http_error(request: Request, exc: Exception) -> Response:
            status = getattr(exc, "status_code", 500)
            return self.error_response(status, f"{request.method} {request.url.path}: {exc}")

        app.add_exception_handler(StarletteHTTPException, http_error)
        return app
