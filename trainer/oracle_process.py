"""An oracle in a child process on a free loopback port: for the demo, for the command-line tools
when no ``--oracle-url`` is given, and for the benchmarks."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO

from trainer.client import OracleClient
from trainer.launch import die_with_parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def spawn(
    port: int, cache_dir: Path, log: IO[bytes] | int, chain: str = "cache,heuristic", **env: str
) -> subprocess.Popen[bytes]:
    """``python -m oracle_service`` on ``127.0.0.1:port`` with ``chain`` and ``cache_dir``, its
    output into ``log``; ``env`` adds settings (``ORACLE_ADMIN_KEY=...``). The caller's
    ``ORACLE_API_KEY`` is not passed on: the child answers without one."""
    environ = dict(os.environ)
    environ.pop("ORACLE_API_KEY", None)
    environ.update(ORACLE_CHAIN=chain, ORACLE_CACHE_DIR=str(cache_dir), **env)
    return launch(port, log, environ)


def launch(
    port: int,
    log: IO[bytes] | int,
    environ: Mapping[str, str],
    *,
    prefix: Sequence[str] = (),
    cwd: Path | None = None,
    with_parent: bool = True,
) -> subprocess.Popen[bytes]:
    """``python -m oracle_service`` on ``127.0.0.1:port`` with exactly the environment
    ``environ``, its output into ``log``, through ``prefix`` when given (a command, e.g.
    ``unshare --pid --fork``). The child ends with its parent
    (:func:`~trainer.launch.die_with_parent`) unless ``with_parent`` is False: Linux ties that to
    the starting *thread*, so a child started from a pool's thread that ends first needs False."""
    command = [sys.executable, "-m", "oracle_service", "--host", "127.0.0.1", "--port", str(port)]
    return subprocess.Popen(
        [*prefix, *command],
        env=dict(environ),
        cwd=cwd,
        stdout=log,
        stderr=subprocess.STDOUT,
        preexec_fn=die_with_parent if with_parent else None,
    )


#: [s] how long a starting oracle may take to be ready: one that loads a surrogate model imports
#: scikit-learn and skops first (about 7 s here, several times that on a loaded machine).
STARTUP_TIMEOUT = 120.0


def stop(process: subprocess.Popen[bytes], timeout: float = 10.0) -> None:
    """SIGTERM (uvicorn shuts down cleanly), then SIGKILL after ``timeout`` seconds."""
    process.terminate()
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


@contextlib.contextmanager
def local_oracle(
    cache_dir: Path | None = None, chain: str = "cache,heuristic", **env: str
) -> Iterator[str]:
    """Start ``python -m oracle_service`` on a free loopback port; yields its URL.

    ``cache_dir`` defaults to a temporary directory (answers and jobs are then forgotten).
    """
    with contextlib.ExitStack() as stack:
        if cache_dir is None:
            cache_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="oracle-")))
        cache_dir.mkdir(parents=True, exist_ok=True)
        port = free_port()
        log_path = cache_dir / "oracle.log"
        process = spawn(port, cache_dir, stack.enter_context(log_path.open("ab")), chain, **env)
        url = f"http://127.0.0.1:{port}"
        try:
            try:
                with OracleClient(url) as client:
                    client.wait_ready(STARTUP_TIMEOUT, process)
            except Exception as exc:
                tail = log_path.read_text(errors="replace")[-2000:]
                raise RuntimeError(f"the local oracle did not start:\n{tail}") from exc
            yield url
        finally:
            stop(process)
