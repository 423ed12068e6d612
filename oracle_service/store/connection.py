"""The Redis connection of ``ORACLE_STORE=redis://...``, shared by every replica of the oracle.

Unset, the service keeps its state in files under ``ORACLE_CACHE_DIR`` (diskcache and SQLite),
which processes on one host share. Set, every piece of shared state lives in one Redis database
under keys that start with :data:`PREFIX`, so that any number of replicas on any hosts serve as
one oracle. This module only opens the connection and names the keys; the stores that use it
live beside their embedded twins.

``redis`` (the ``store`` extra) is imported here and nowhere else at module level, so a service
that never sets ``ORACLE_STORE`` does not need it.

The stores use the synchronous client, from the event loop as the embedded stores use SQLite:
their callers (the chain's cache writes, the label worker's process, the ledger inside an LLM
call) are synchronous, one command on a LAN is a fraction of a millisecond, and
:class:`RedisStore` bounds what a Redis that does not answer can cost (its breaker fails fast
between tries). One :class:`RedisStore` per process (``replicas.open_shared``) serves them all,
the label jobs (:attr:`RedisStore.text`, from threads) and the teacher's queue
(:attr:`RedisStore.aio`, on the event loop) included: one replica id, one breaker, one policy.
"""

from __future__ import annotations

import collections
import logging
import os
import secrets
import socket
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

from oracle_service.errors import ConfigError, StoreUnavailable
from oracle_service.redis_health import StoreHealth

log = logging.getLogger(__name__)
T = TypeVar("T")

PREFIX = "oracle:"  # every key of the service starts with this
SOCKET_TIMEOUT_S = 2.0  # a Redis that does not answer within this long counts as unreachable
PROBE_TTL_MS = 1000  # [ms] the key of a probe (is a refusing Redis taking writes?) lives


def key(*parts: str) -> str:
    """``oracle:<part>:<part>...``: the one place keys are spelled."""
    return PREFIX + ":".join(parts)


def _from_url(module: str, url: str, decode_responses: bool, options: dict[str, Any]) -> Any:
    """``<module>.Redis.from_url`` with the service's timeouts; ConfigError without the client."""
    import importlib

    try:
        redis = importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ConfigError(
            "ORACLE_STORE names a Redis server but the redis client is not installed: "
            "pip install 'llm-reward-oracle[store]'"
        ) from exc
    options.setdefault("socket_timeout", SOCKET_TIMEOUT_S)
    options.setdefault("socket_connect_timeout", SOCKET_TIMEOUT_S)
    options.setdefault("health_check_interval", 10)
    return redis.Redis.from_url(url, decode_responses=decode_responses, **options)


def connect(url: str, *, decode_responses: bool = False, **options: Any) -> Any:
    """A ``redis.Redis`` client for ``url`` (a pool of connections, safe across threads).

    The connection is lazy: an unreachable server is found at the first command, which raises
    ``redis.exceptions.ConnectionError`` (or ``TimeoutError``) after at most
    :data:`SOCKET_TIMEOUT_S`.
    """
    return _from_url("redis", url, decode_responses, options)


def connect_async(url: str, *, decode_responses: bool = False, **options: Any) -> Any:
    """The asyncio twin of :func:`connect` (``redis.asyncio.Redis``), for the event loop."""
    return _from_url("redis.asyncio", url, decode_responses, options)


def redacted(url: str) -> str:
    """``url`` without its password, for logs and status lines."""
    scheme, sep, rest = url.partition("://")
    credentials, at, host = rest.rpartition("@")
    if not at:
        return url
    user = credentials.partition(":")[0]
    return f"{scheme}{sep}{user + ':' if user else ''}***@{host}"


class RedisStore:
    """One process's handle on the shared store: a client, its replica identity and a breaker.

    Every command goes through :meth:`run`. A Redis that does not answer raises
    :class:`~oracle_service.errors.StoreUnavailable` there, and for ``retry_interval`` seconds
    after that every call raises it again at once, without touching the network: with Redis
    down, a request pays one failed connection per interval, not one per lookup, and the event
    loop is never held longer than :data:`SOCKET_TIMEOUT_S`. A Redis that refuses ("not now":
    full memory, a read-only replica, ...) raises its subclass
    :class:`~oracle_service.errors.StoreRefused`, with no breaker: reads it still serves go on
    (:mod:`oracle_service.redis_health` tells these apart and says each change once). The
    client retries a command once, at once (a pooled connection that Redis dropped on a
    restart), never with backoff: redis-py's default would spend seconds per command on a dead
    server. Commands that change state are
    Lua scripts written to be safe when that retry (or one of :class:`Backlog`) runs them twice.

    ``replica`` names this process in the store (``host-pid-nonce``; the nonce, 64 random bits
    made at start, tells a restarted container's PID 1 from the one before): reservations, locks
    and label job leases carry it, and :meth:`start_heartbeat` keeps it alive in :func:`key`
    ``("replicas")``.

    Three clients share those options: :attr:`client` (bytes), :attr:`text` (strings, for the
    label jobs) and :attr:`aio` (``redis.asyncio``, strings, for the teacher's queue and the
    cache's lookups); the last two are opened at first use. :meth:`run` and :meth:`arun` share
    one breaker. What runs on the event loop: the cache's lookups and the teacher's queue with
    :attr:`aio`, the chain's and label jobs' commands in a worker thread; the budget's and the
    single-flight locks' commands of an LLM call still run synchronously (a reservation taken
    in a thread that its request stopped waiting for would be lost to the ledger), each held to
    :data:`SOCKET_TIMEOUT_S` and then, while Redis is away, refused at once by the breaker.
    """

    def __init__(
        self,
        url: str,
        *,
        replica: str | None = None,
        retry_interval: float = 0.5,
        heartbeat_s: float = 10.0,
        client: Any = None,
    ) -> None:
        import redis

        self.url = url
        self.where = f"redis at {redacted(url)}"
        self.replica = replica or f"{socket.gethostname()}-{os.getpid()}-{secrets.token_hex(8)}"
        self.retry_interval = retry_interval  # [s] of failing fast after Redis did not answer
        self.heartbeat_s = heartbeat_s  # [s] a replica not heard from this long is dead
        self.client = client if client is not None else connect(url, retry=_one_quick_retry())
        self._text: Any = None
        self._aio: Any = None
        self.health = StoreHealth(self.where, retry_interval)
        self._probe_key = key("probe", self.replica)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._beat: threading.Thread | None = None
        self._heartbeat = self.client.register_script(_HEARTBEAT)
        self._faults = (redis.ConnectionError, redis.TimeoutError, redis.ResponseError)

    @property
    def error(self) -> str | None:
        """Why the store cannot be used now (unreachable, or refusing writes); None while it
        answers and takes writes."""
        return self.health.problem

    @property
    def reachable(self) -> bool:
        return self.error is None

    @property
    def state(self) -> str:
        """One line for ``/ready``: the store answers, or why not."""
        return self.error or f"{self.where} answers"

    @property
    def text(self) -> Any:
        """The synchronous client with ``decode_responses`` (strings), same options."""
        with self._lock:
            if self._text is None:
                self._text = connect(self.url, decode_responses=True, retry=_one_quick_retry())
            return self._text

    @property
    def aio(self) -> Any:
        """The ``redis.asyncio`` client (strings), same options; its connections belong to the
        event loop that first uses them (the service's)."""
        with self._lock:
            if self._aio is None:
                self._aio = connect_async(
                    self.url, decode_responses=True, retry=_one_quick_retry(asyncio=True)
                )
            return self._aio

    def run(self, what: str, command: Callable[[Any], T], *, text: bool = False) -> T:
        """``command(client)`` (:attr:`text` if ``text``); raises StoreUnavailable (naming
        ``what``) when Redis is away, StoreRefused when it refuses."""
        self.health.check(what)
        try:
            result = command(self.text if text else self.client)
        except self._faults as exc:
            raise self.health.failed(what, exc) from exc
        self.health.answered()
        if self.health.probe_due():
            self._probe()
        return result

    async def arun(self, what: str, command: Callable[[Any], Awaitable[T]]) -> T:
        """``await command(aio)``: :meth:`run` for the event loop, with the same breaker."""
        self.health.check(what)
        try:
            result = await command(self.aio)
        except self._faults as exc:
            raise self.health.failed(what, exc) from exc
        self.health.answered()
        if self.health.probe_due():
            try:
                await self.aio.set(self._probe_key, "1", px=PROBE_TTL_MS)
            except self._faults as exc:
                self.health.failed("a probe", exc)
            else:
                self.health.probed()
        return result

    def _probe(self) -> None:
        """Whether a refusing Redis takes writes again: a key that expires at once."""
        try:
            self.client.set(self._probe_key, b"1", px=PROBE_TTL_MS)
        except self._faults as exc:
            self.health.failed("a probe", exc)
        else:
            self.health.probed()

    def script(self, text: str) -> Any:
        """A Lua script registered on the client (reloaded by redis-py after a restart)."""
        return self.client.register_script(text)

    # -- liveness ---------------------------------------------------------------------------
    def beat(self) -> None:
        """Renew this replica's heartbeat now (Redis's clock, so hosts need not agree)."""
        ttl_ms = str(int(self.heartbeat_s * 1000))
        self.run(
            "heartbeat",
            lambda c: self._heartbeat(keys=[key("replicas")], args=[self.replica, ttl_ms]),
        )

    def start_heartbeat(self) -> None:
        """Renew the heartbeat every third of its life in a thread of its own (a busy event
        loop must not make a live replica look dead)."""

        if self._beat is not None:
            return
        self._beat = threading.Thread(target=self._beating, name="store-heartbeat", daemon=True)
        self._beat.start()

    def _beating(self) -> None:
        while True:
            try:
                self.beat()
            except StoreUnavailable:
                pass  # said once by the health; renewed (a refusal found over) once Redis is back
            except Exception:
                log.exception("heartbeat of %s failed", self.replica)
            if self._stop.wait(self.heartbeat_s / 3):
                return

    def close(self) -> None:
        """Stop the heartbeat and leave the replicas set: what this replica still holds is
        released as a dead one's at once, not after its heartbeat expires."""
        self._stop.set()
        if self._beat is not None:
            self._beat.join(5)
            self._beat = None
            try:
                self.run("leaving", lambda c: c.zrem(key("replicas"), self.replica))
            except StoreUnavailable:
                pass
        self.client.close()
        if self._text is not None:
            self._text.close()

    async def aclose(self) -> None:
        """:meth:`close`, and the asyncio client's connections (on the loop that made them)."""
        if self._aio is not None:
            await self._aio.aclose()
            self._aio = None
        self.close()


_HEARTBEAT = """
local t = redis.call('TIME')
local now = tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
redis.call('ZADD', KEYS[1], now + tonumber(ARGV[2]), ARGV[1])
return now
"""


def _one_quick_retry(asyncio: bool = False) -> Any:
    from redis.backoff import NoBackoff

    if asyncio:
        from redis.asyncio.retry import Retry as AsyncRetry

        return AsyncRetry(NoBackoff(), 1)
    from redis.retry import Retry

    return Retry(NoBackoff(), 1)


class Backlog:
    """Writes that must reach the store (settlements, answers that cost money), kept in memory
    while it is away and replayed in order by a thread once it answers.

    Each entry is an idempotent command (a script keyed by an id of its own), so replaying one
    whose first try Redis applied before the connection dropped changes nothing. What is still
    here when the process dies is lost; for the ledger that is safe (the reservation stays in
    the store and becomes uncertain spend when the heartbeat of this replica expires).
    """

    def __init__(self, store: RedisStore, what: str, limit: int = 100_000) -> None:

        self.store = store
        self.what = what
        self.limit = limit  # entries kept at most; beyond, the oldest is dropped (and logged)
        self._entries: collections.deque[tuple[str, Callable[[Any], Any]]] = collections.deque()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.dropped = 0

    def __len__(self) -> int:
        return len(self._entries)

    def add(self, what: str, command: Callable[[Any], Any]) -> None:

        with self._lock:
            if len(self._entries) >= self.limit:
                lost, _ = self._entries.popleft()
                self.dropped += 1
                log.error("%s backlog full: %s dropped", self.what, lost)
            self._entries.append((what, command))
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._replay_loop, name=f"{self.what}-backlog", daemon=True
                )
                self._thread.start()
        self._wake.set()

    def replay(self) -> int:
        """Run what waits, oldest first, until the store refuses; returns how many remain."""
        while True:
            with self._lock:
                if not self._entries:
                    return 0
                what, command = self._entries[0]
            try:
                self.store.run(what, command)
            except StoreUnavailable:
                return len(self._entries)
            except Exception:
                log.exception("%s: %s failed and is dropped", self.what, what)
            with self._lock:
                self._entries.popleft()

    def _replay_loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.store.retry_interval)
            self._wake.clear()
            if self._entries and self.replay() == 0:
                log.info("%s backlog replayed", self.what)

    def close(self, timeout: float = 5.0) -> None:
        """Replay what can be within ``timeout`` seconds; say what could not."""

        deadline = time.monotonic() + timeout
        while self._entries and time.monotonic() < deadline:
            if self.replay() == 0:
                break
            time.sleep(self.store.retry_interval)
        self._stop.set()
        self._wake.set()
        if self._entries:
            log.error(
                "%d %s writes not made: %s is unreachable", len(self), self.what, self.store.where
            )
