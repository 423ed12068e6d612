"""Injected faults: which kinds exist, which call gets which, and a dropped connection.

A fake draws one fault kind per completion call from its :class:`FaultPlan` (a schedule first,
then a seeded coin); ``"ok"`` is a normal answer. :class:`DropConnection` is how the
``"disconnect"`` kind hangs up on the client.
"""

from __future__ import annotations

import random
from collections import deque
from collections.abc import Iterable, Sequence

from starlette.responses import Response
from starlette.types import Receive, Scope, Send

FAULT_KINDS = frozenset({"ok", "429", "500", "503", "529", "timeout", "garbage", "disconnect"})
"""Fault names a schedule may hold; ``"ok"`` is a normal answer."""

STATUS_FAULTS = frozenset({"429", "500", "503", "529"})
"""Faults answered at once with an HTTP error status."""

DEFAULT_RANDOM_KINDS = ("429", "529", "500", "garbage")
"""Kinds that ``fault_rate`` picks among unless told otherwise (no ``timeout``: it is slow)."""


def check_kinds(kinds: Iterable[str], what: str = "fault") -> list[str]:
    """``kinds`` as a list; :class:`ValueError` naming any that is not in :data:`FAULT_KINDS`."""
    out = list(kinds)
    bad = [k for k in out if k not in FAULT_KINDS]
    if bad:
        raise ValueError(f"unknown {what} kind(s) {bad!r}; expected some of {sorted(FAULT_KINDS)}")
    return out


class FaultPlan:
    """Which fault the next call gets: a schedule first, then a seeded coin.

    ``schedule`` is consumed one entry per call; once it is empty each call is faulted with
    probability ``rate``, the kind drawn uniformly from ``kinds`` by ``random.Random(seed)``.
    Not thread-safe by itself: the owning server holds its lock around :meth:`next`.
    """

    def __init__(
        self,
        schedule: Iterable[str] = (),
        rate: float = 0.0,
        kinds: Sequence[str] = DEFAULT_RANDOM_KINDS,
        seed: int = 0,
    ) -> None:
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"fault_rate must be in [0, 1], got {rate!r}")
        self.schedule: deque[str] = deque(check_kinds(schedule))
        self.rate = rate
        self.kinds = tuple(check_kinds(kinds))
        if rate > 0 and not self.kinds:
            raise ValueError("fault_rate > 0 needs at least one fault kind")
        self.seed = seed
        self._rng = random.Random(seed)

    def next(self) -> str:
        if self.schedule:
            return self.schedule.popleft()
        if self.rate > 0 and self._rng.random() < self.rate:
            return self._rng.choice(self.kinds)
        return "ok"


class DropConnection(Response):
    """An ASGI response that promises a body it never sends, so the server closes the socket.

    uvicorn closes the transport when an app returns mid-response, which the client sees as the
    peer hanging up (``httpx.RemoteProtocolError`` → the SDKs' ``APIConnectionError``).
    """

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        await send(
            {
                "type": "http.response.start",
                "status": 200,
                "headers": [(b"content-type", b"application/json"), (b"content-length", b"1000")],
            }
        )
        await send({"type": "http.response.body", "body": b'{"id": ', "more_body": True})
