"""The Redis connection of ``ORACLE_STORE=redis://...``, shared by every replica of the oracle.

Unset, the service keeps its state in files under ``ORACLE_CACHE_DIR`` (diskcache and SQLite),
which processes on one host share. Set, every piece of shared state lives in one Redis database
under keys that start with :data:`PREFIX`, so that any number of replicas on any hosts serve as
one oracle. This module only opens the connection and names the keys; the stores that use it
live beside their embedded twins, one folder per concept.

``redis`` (the ``store`` extra) is imported here and nowhere else at module level, so a service
that never sets ``ORACLE_STORE`` does not need it.

**No Redis command runs synchronously on the event loop.** The stores talk to Redis through
:meth:`RedisStore.arun`, with redis-py's asyncio client (:attr:`RedisStore.aio`): a Redis that
does not answer holds the requests that wait on it, for at most about twice
:data:`SOCKET_TIMEOUT_S` (one try and the client's one quick retry), never the loop, so
``/health`` and the answers held in memory keep answering. One caller uses the synchronous client
(:meth:`RedisStore.run`): the heartbeat, a thread of its own (a busy loop must not make a live
replica look dead); ``run`` refuses to run on a thread that runs an event loop.

One :class:`RedisStore` per process (``http.composition.open_shared``) serves them all: one
replica id, one breaker, one policy.
"""

from __future__ import annotations

import asyncio
import importlib
import logging
import os
import secrets
import socket
import threading
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any, TypeVar

from oracle_service.errors import ConfigError, StoreUnavailable
from oracle_service.store.health import StoreHealth

if TYPE_CHECKING:
    import redis as sync_redis
    import redis.asyncio as async_redis
    from redis.asyncio.client import Pipeline
    from redis.commands.core import AsyncScript

    #: The asyncio client (strings: ``decode_responses``).
    Client = async_redis.Redis
    #: A command or a pipeline that a script may be run on.
    Target = async_redis.Redis | Pipeline
else:
    Client = Any
    Target = Any
    AsyncScript = Any

log = logging.getLogger(__name__)
T = TypeVar("T")

PREFIX = "oracle:"  # every key of the service starts with this
SOCKET_TIMEOUT_S = 2.0  # a Redis that does not answer within this long counts as unreachable
PROBE_TTL_MS = 1000  # [ms] the key of a probe (is a refusing Redis taking writes?) lives

#: One command for :meth:`RedisStore.arun`: given the asyncio client, the awaitable reply.
Command = Callable[["Client"], Awaitable[T]]


def key(*parts: str) -> str:
    """``oracle:<part>:<part>...``: the one place keys are spelled."""
    return PREFIX + ":".join(parts)


def honour_cancel() -> None:
    """Raise this task's cancellation if one was requested and swallowed. redis-py's asyncio
    client can end a command normally, or with one of its own errors, when the task was
    cancelled during it (seen on 3.11 at shutdown: a pop, a scan of the label jobs); a loop
    that goes on after it would never let the service stop. Every loop that talks to Redis
    calls this once a turn."""
    task = asyncio.current_task()
    if task is not None and task.cancelling():
        raise asyncio.CancelledError


def _module(name: str) -> Any:
    try:
        return importlib.import_module(name)
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ConfigError(
            "ORACLE_STORE names a Redis server but the redis client is not installed: "
            "pip install 'llm-reward-oracle[store]'"
        ) from exc


def _options(options: dict[str, Any]) -> dict[str, Any]:
    options.setdefault("socket_timeout", SOCKET_TIMEOUT_S)
    options.setdefault("socket_connect_timeout", SOCKET_TIMEOUT_S)
    options.setdefault("health_check_interval", 10)
    return options


def connect(url: str, *, decode_responses: bool = False, **options: Any) -> sync_redis.Redis:
    """A synchronous ``redis.Redis`` client for ``url`` (a pool, safe across threads), with the
    service's timeouts: for tests, tools and threads, never the event loop.

    The connection is lazy: an unreachable server is found at the first command, which raises
    ``redis.exceptions.ConnectionError`` (or ``TimeoutError``) after at most
    :data:`SOCKET_TIMEOUT_S`.
    """
    redis = _module("redis")
    client: sync_redis.Redis = redis.Redis.from_url(
        url, decode_responses=decode_responses, **_options(options)
    )
    return client


def connect_async(url: str, **options: Any) -> Client:
    """The ``redis.asyncio.Redis`` client for ``url`` (strings), with the service's timeouts.

    redis-py's asyncio connections bound each read by ``socket_timeout`` (``asyncio.timeout``
    around the reply) and raise ``redis.exceptions.TimeoutError``; a refused or dropped
    connection raises ``redis.exceptions.ConnectionError``: the same classes as the synchronous
    client, which :class:`~oracle_service.store.health.StoreHealth` reads."""
    redis = _module("redis.asyncio")
    client: Client = redis.Redis.from_url(url, decode_responses=True, **_options(options))
    return client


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

    Every command goes through :meth:`arun` (on the event loop) or :meth:`run` (in a thread).
    A Redis that does not answer raises :class:`~oracle_service.errors.StoreUnavailable` there,
    and for ``retry_interval`` seconds after that every call raises it again at once, without
    touching the network: with Redis down, a request pays one failed connection per interval,
    not one per lookup. A Redis that refuses ("not now": full memory, a read-only replica, ...)
    raises its subclass :class:`~oracle_service.errors.StoreRefused`, with no breaker: reads it
    still serves go on (:mod:`oracle_service.store.health` tells these apart and says each
    change once). The client retries a command once, at once (a pooled connection that Redis
    dropped on a restart), never with backoff: redis-py's default would spend seconds per
    command on a dead server. Commands that change state are Lua scripts written to be safe when
    that retry (or one of :class:`~oracle_service.store.backlog.Backlog`) runs them twice.

    ``replica`` names this process in the store (``host-pid-nonce``; the nonce, 64 random bits
    made at start, tells a restarted container's PID 1 from the one before): reservations, locks
    and label job leases carry it, and :meth:`start_heartbeat` keeps it alive in :func:`key`
    ``("replicas")``.

    Two clients share those options: :attr:`aio` (``redis.asyncio``, strings), the stores'
    client, whose connections belong to the event loop that first uses them, and :attr:`text`
    (synchronous, strings) for the heartbeat's thread. Both are opened at first use.
    """

    def __init__(
        self,
        url: str,
        *,
        replica: str | None = None,
        retry_interval: float = 0.5,
        heartbeat_s: float = 10.0,
    ) -> None:
        redis = _module("redis")
        self.url = url
        self.where = f"redis at {redacted(url)}"
        self.replica = replica or f"{socket.gethostname()}-{os.getpid()}-{secrets.token_hex(8)}"
        self.retry_interval = retry_interval  # [s] of failing fast after Redis did not answer
        self.heartbeat_s = heartbeat_s  # [s] a replica not heard from this long is dead
        self._text: sync_redis.Redis | None = None
        self._aio: Client | None = None
        self.health = StoreHealth(self.where, retry_interval)
        self._probe_key = key("probe", self.replica)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._beat: threading.Thread | None = None
        self._faults: tuple[type[Exception], ...] = (
            redis.ConnectionError,
            redis.TimeoutError,
            redis.ResponseError,
        )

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
    def text(self) -> sync_redis.Redis:
        """The synchronous client (strings), for threads and other processes: never the loop."""
        with self._lock:
            if self._text is None:
                self._text = connect(self.url, decode_responses=True, retry=_one_quick_retry())
            return self._text

    @property
    def aio(self) -> Client:
        """The ``redis.asyncio`` client (strings); its connections belong to the event loop
        that first uses them (the service's)."""
        with self._lock:
            if self._aio is None:
                self._aio = connect_async(self.url, retry=_one_quick_retry(asyncio=True))
            return self._aio

    def script(self, text: str) -> AsyncScript:
        """A Lua script registered on :attr:`aio` (reloaded by redis-py after a restart); call
        it as ``await script(keys=..., args=..., client=...)``."""
        return self.aio.register_script(text)

    async def arun(self, what: str, command: Command[T]) -> T:
        """``await command(aio)``; raises StoreUnavailable (naming ``what``) when Redis is
        away, StoreRefused when it refuses."""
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

    def run(self, what: str, command: Callable[[sync_redis.Redis], T]) -> T:
        """``command(text)`` with the same breaker, for a thread of its own (the heartbeat's);
        on a thread that runs an event loop it raises RuntimeError: :meth:`arun` is the way
        there, so that no Redis command ever holds the loop."""
        try:
            asyncio.get_running_loop()
        except RuntimeError:
            pass
        else:
            raise RuntimeError(f"{what}: a synchronous Redis command on the event loop")
        self.health.check(what)
        try:
            result = command(self.text)
        except self._faults as exc:
            raise self.health.failed(what, exc) from exc
        self.health.answered()
        if self.health.probe_due():
            try:
                self.text.set(self._probe_key, "1", px=PROBE_TTL_MS)
            except self._faults as exc:
                self.health.failed("a probe", exc)
            else:
                self.health.probed()
        return result

    # -- liveness ---------------------------------------------------------------------------
    def beat(self) -> None:
        """Renew this replica's heartbeat now (Redis's clock, so hosts need not agree); from
        the heartbeat's thread (synchronous)."""
        ttl_ms = str(int(self.heartbeat_s * 1000))
        self.run(
            "heartbeat",
            lambda c: c.eval(_HEARTBEAT, 1, key("replicas"), self.replica, ttl_ms),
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

    def _stop_heartbeat(self) -> bool:
        """Stop the heartbeat's thread; whether it was running."""
        self._stop.set()
        beat, self._beat = self._beat, None
        if beat is None:
            return False
        beat.join(5)
        return True

    async def aclose(self) -> None:
        """Stop the heartbeat and leave the replicas set (what this replica still holds is
        released as a dead one's at once, not after its heartbeat expires), then close the
        clients (the asyncio one on the loop that made it)."""
        if await asyncio.to_thread(self._stop_heartbeat):
            try:
                await self.arun("leaving", lambda c: c.zrem(key("replicas"), self.replica))
            except StoreUnavailable:
                pass
        if self._aio is not None:
            await self._aio.aclose()
            self._aio = None
        if self._text is not None:
            self._text.close()
            self._text = None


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
