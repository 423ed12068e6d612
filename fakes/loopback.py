"""Serving an ASGI app on loopback from a daemon thread, for the length of a test.

:class:`LoopbackServer` binds ``127.0.0.1`` on a free port, runs uvicorn in a thread and stops
it again quickly (tests start and stop a fake per test). It knows nothing about LLMs: a
subclass supplies the app (:meth:`LoopbackServer._build_app`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import AsyncIterator
from types import TracebackType
from typing import Self

import uvicorn
from fastapi import FastAPI

log = logging.getLogger(__name__)


class _Server(uvicorn.Server):
    """uvicorn's server, checking for ``should_exit`` every 10 ms instead of every 100 ms.

    Tests start and stop a fake per test, so the stop latency adds up; the tick only refreshes
    the ``date`` header (every 10th tick here, i.e. every 0.1 s) besides checking for exit.
    """

    async def main_loop(self) -> None:
        if not hasattr(self, "on_tick"):  # a uvicorn without the hook: keep its loop
            await super().main_loop()
            return
        counter = 0
        while not await self.on_tick(counter):
            counter = (counter + 1) % 864_000
            await asyncio.sleep(0.01)


class LoopbackServer(ABC):
    """An app served on a free loopback port: :meth:`start` / :meth:`stop`, or ``with``.

    ``_closing`` is set when the server stops, so handlers sleeping on it (see
    :meth:`_sleep`) wake at once instead of holding the shutdown.
    """

    #: Name used in thread names and log lines.
    provider = "llm"

    def __init__(self, host: str = "127.0.0.1") -> None:
        self.host = host
        self._server: uvicorn.Server | None = None
        self._thread: threading.Thread | None = None
        self._socket: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closing: asyncio.Event | None = None
        self.port: int | None = None

    @abstractmethod
    def _build_app(self) -> FastAPI: ...

    @contextlib.asynccontextmanager
    async def _lifespan(self, app: FastAPI) -> AsyncIterator[None]:
        self._loop = asyncio.get_running_loop()
        self._closing = asyncio.Event()
        yield

    async def _sleep(self, seconds: float) -> None:
        """Sleep without blocking other requests; cut short when the server stops."""
        if seconds <= 0:
            return
        if self._closing is None:
            await asyncio.sleep(seconds)
            return
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._closing.wait(), seconds)

    @property
    def url(self) -> str:
        """``http://127.0.0.1:<port>``, without a trailing slash."""
        if self.port is None:
            raise RuntimeError(f"{type(self).__name__} is not running; call start() first")
        return f"http://{self.host}:{self.port}"

    def start(self, timeout: float = 10.0, port: int = 0) -> Self:
        """Serve on ``port`` (0: a free one) and return once the port answers."""
        if self._thread is not None:
            raise RuntimeError(f"{type(self).__name__} is already running on {self.url}")
        # proto=IPPROTO_TCP, not 0: asyncio turns Nagle off (TCP_NODELAY) only on sockets that
        # say they are TCP, and with Nagle on every keep-alive response waited ~40 ms for the
        # client's delayed ACK between its header and body writes.
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((self.host, port))
        sock.listen(128)
        self._socket = sock
        self.port = int(sock.getsockname()[1])
        config = uvicorn.Config(
            self._build_app(),
            loop="asyncio",
            http="h11",
            ws="none",
            lifespan="on",
            log_config=None,  # leave the test process's logging configuration alone
            access_log=False,
            timeout_graceful_shutdown=2,
        )
        self._server = _Server(config)
        self._thread = threading.Thread(
            target=self._server.run,
            kwargs={"sockets": [sock]},
            name=f"fake-{self.provider}-{self.port}",
            daemon=True,
        )
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"fake {self.provider} server did not start on port {self.port}")
            time.sleep(0.005)
        # `started` is set once uvicorn listens; a connect proves the port answers.
        with socket.create_connection((self.host, self.port), timeout=timeout):
            pass
        log.debug("fake %s server listening on %s", self.provider, self.url)
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the server, wake sleeping requests, join the thread and free the port."""
        server, thread = self._server, self._thread
        if server is not None:
            if self._loop is not None and self._closing is not None and not self._loop.is_closed():
                with contextlib.suppress(RuntimeError):  # loop already stopped
                    self._loop.call_soon_threadsafe(self._closing.set)
            server.should_exit = True
        if thread is not None:
            thread.join(timeout / 2)
            if thread.is_alive() and server is not None:
                server.force_exit = True
                thread.join(timeout / 2)
            if thread.is_alive():
                log.warning("fake %s server thread did not stop", self.provider)
        if self._socket is not None:
            self._socket.close()
        self._server = self._thread = self._socket = None
        self._loop = self._closing = None
        self.port = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
