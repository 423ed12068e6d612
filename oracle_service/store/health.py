"""Whether the shared store answers and takes writes, what Redis's errors mean, and saying so once.

A command can fail in three ways, and :class:`StoreHealth` tells them apart:

* **unreachable**: no answer (``ConnectionError``, ``TimeoutError``, a server still loading its
  append-only file). Each try may cost
  :data:`~oracle_service.store.connection.SOCKET_TIMEOUT_S`, so a breaker opens: for
  ``retry_interval`` every command fails at once, without the network.
* **refusing**: Redis answers, at once, with a "not now" error (:func:`refusal`): full memory
  under ``noeviction`` (``OOM``), a read-only replica (``READONLY``), a failed disk write
  (``MISCONF``), too few replicas (``NOREPLICAS``), a script running too long (``BUSY``), a
  cluster that is resharding or down (``TRYAGAIN``, ``MASTERDOWN``, ``CLUSTERDOWN``). A refused
  command costs one round trip, so no breaker: the reads that Redis still serves (cache
  lookups, the stored chain, job status) go on. Neither they nor deletions (which a full
  memory allows) show that writes are taken again: a refusal ends when a **probe** succeeds, a
  ``SET`` of a key that expires at once (:meth:`StoreHealth.probe_due`), tried after a command
  succeeds, at most once per ``retry_interval``.
* **a fault of the command** (``WRONGTYPE``, a script's bug): raised as it is, a bug to fix.

The first two raise :class:`~oracle_service.errors.StoreUnavailable` (a refusal its subclass
:class:`~oracle_service.errors.StoreRefused`): the routes that need the store answer 503 with
``Retry-After``, an LLM link passes (fail closed), and writes that must not be lost wait in a
:class:`~oracle_service.store.backlog.Backlog`.

redis-py 8 raises ``OOM``, ``READONLY``, ``TRYAGAIN`` and ``MASTERDOWN`` as classes of their own
whose message no longer starts with the code (and ``LOADING`` as a ``ConnectionError``); other
codes come as a plain ``ResponseError`` with the code in ``status_code`` (and, in older
releases, only at the start of the message). :func:`refusal` reads all three.

Each change of state is one log line: when the store starts failing, and when it answers and
takes writes again; a store that flaps is said at most once every :data:`NOTICE_EVERY_S`.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable

from oracle_service.errors import StoreRefused, StoreUnavailable

log = logging.getLogger(__name__)

#: Redis's "not now" error codes: the server cannot do it now; asking later may work.
NOT_NOW = frozenset(
    {
        "BUSY",
        "CLUSTERDOWN",
        "LOADING",
        "MASTERDOWN",
        "MISCONF",
        "NOREPLICAS",
        "OOM",
        "READONLY",
        "TRYAGAIN",
    }
)
NOTICE_EVERY_S = 60.0  # [s] at most one "store fails" line per this long (then a count)


@functools.cache
def _classes() -> tuple[tuple[type[BaseException], str], ...]:
    """redis-py's exception classes of "not now" codes (most derived first)."""
    from redis import exceptions

    names = (
        ("OutOfMemoryError", "OOM"),
        ("ReadOnlyError", "READONLY"),
        ("TryAgainError", "TRYAGAIN"),
        ("MasterDownError", "MASTERDOWN"),
        ("ClusterDownError", "CLUSTERDOWN"),
        ("BusyLoadingError", "LOADING"),
    )
    return tuple(
        (cls, code) for name, code in names if (cls := getattr(exceptions, name, None)) is not None
    )


def refusal(exc: BaseException) -> str | None:
    """The "not now" code of a Redis error (``OOM``, ``READONLY``, ...), None for any other:
    by the exception's class, its ``status_code``, or the first word of its message."""
    code = getattr(exc, "status_code", None)
    if code in NOT_NOW:
        return str(code)
    for cls, named in _classes():
        if isinstance(exc, cls):
            return named
    first = str(exc).split(maxsplit=1)
    return first[0] if first and first[0] in NOT_NOW else None


class StoreHealth:
    """One process's view of its store, shared by every command it sends there."""

    def __init__(
        self, where: str, retry_interval: float, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.where = where  # "redis at redis://host:port/0", for messages
        self.retry_interval = retry_interval  # [s] of failing fast after Redis did not answer
        self.clock = clock  # [s] monotonic
        self.unreachable: str | None = None  # why the last command got no answer
        self.refusing: str | None = None  # the refusal ("OOM: ...") no write has ended yet
        self._down_until = 0.0
        self._next_probe = 0.0  # no probe of a refusing store before this (monotonic)
        self._lock = threading.Lock()
        self._quiet_until = 0.0  # no new "fails" line before this (monotonic)
        self._said = False  # the trouble now was said (so its end is said too)
        self._begun = 0  # troubles begun since the last "fails" line

    @property
    def problem(self) -> str | None:
        """Why the store cannot be used now, or None while it answers and takes writes."""
        if self.unreachable is not None:
            return f"{self.where} is unreachable ({self.unreachable})"
        if self.refusing is not None:
            return f"{self.where} refuses writes now ({self.refusing})"
        return None

    def check(self, what: str) -> None:
        """Raise StoreUnavailable while the breaker is open (Redis did not answer lately)."""
        if self.unreachable is not None and self.clock() < self._down_until:
            raise StoreUnavailable(f"{self.problem}; {what} not done")

    def failed(self, what: str, exc: Exception) -> Exception:
        """What to raise for ``exc``: StoreRefused for a "not now" reply, StoreUnavailable
        for no answer (the breaker opens), ``exc`` itself for a fault of the command."""
        code = refusal(exc)
        answered = code is not None and not _no_answer(exc)
        if code is None and not _no_answer(exc):
            return exc
        detail = f"{code}: {exc}" if answered else f"{type(exc).__name__}: {exc}"
        with self._lock:
            before = self._kind()
            if answered:
                self.refusing = detail
            else:
                self.unreachable = detail
                self._down_until = self.clock() + self.retry_interval
            began = self._kind() != before  # a new trouble, or another kind of it
            if began:
                self._said = False
            message = f"{self.problem}; {what} not done"
            notice = self._notice(began)
        if notice is not None:
            log.error("%s", notice)
        return StoreRefused(message) if answered else StoreUnavailable(message)

    def answered(self) -> None:
        """A command succeeded: Redis answers (whether it takes writes, a probe says)."""
        if self.unreachable is not None:
            with self._lock:
                self.unreachable = None
            self._maybe_over()

    def probe_due(self) -> bool:
        """Whether to probe now: Redis refused lately and was not probed this interval."""
        if self.refusing is None:
            return False
        now = self.clock()
        with self._lock:
            if now < self._next_probe:
                return False
            self._next_probe = now + self.retry_interval
            return True

    def probed(self) -> None:
        """A probe's write was taken: the refusal is over."""
        with self._lock:
            self.refusing = None
        self._maybe_over()

    def _kind(self) -> str | None:
        return "unreachable" if self.unreachable else "refusing" if self.refusing else None

    def _maybe_over(self) -> None:
        with self._lock:
            ended = self.problem is None and self._said
            if ended:
                self._said = False
        if ended:
            log.warning("%s answers and takes writes again", self.where)

    def _notice(self, began: bool) -> str | None:
        """The line that says the trouble now, or None: said already, or another was said
        less than NOTICE_EVERY_S ago (then it is said at a failure after that, with how many
        troubles began meanwhile). Under the lock."""
        now = self.clock()
        self._begun += began
        if self._said or now < self._quiet_until:
            return None
        self._quiet_until = now + NOTICE_EVERY_S
        self._said = True
        more, self._begun = self._begun - 1, 0
        since = f" (it began {more} more times since the last notice)" if more > 0 else ""
        return f"{self.problem}{since}"


def _no_answer(exc: Exception) -> bool:
    """Whether ``exc`` means Redis gave no answer (a lost connection, a timeout, loading)."""
    import redis

    return isinstance(exc, redis.ConnectionError | redis.TimeoutError)
