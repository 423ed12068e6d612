"""An oracle in a child process on a free loopback port: for the demo, for the command-line tools
when no ``--oracle-url`` is given, and for the benchmarks. Started, waited on and stopped by the
project's one launcher, :mod:`common.processes`."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO

from common.processes import http_ok, start, start_on_free_port, stop


def command(port: int) -> list[str]:
    """``python -m oracle_service`` on ``127.0.0.1:port``, with this process's Python."""
    return [sys.executable, "-m", "oracle_service", "--host", "127.0.0.1", "--port", str(port)]


def spawn(
    port: int, cache_dir: Path, log: IO[bytes] | int, chain: str = "cache,heuristic", **env: str
) -> subprocess.Popen[bytes]:
    """``python -m oracle_service`` on ``127.0.0.1:port`` with ``chain`` and ``cache_dir``, its
    output into ``log``; ``env`` adds settings (``ORACLE_ADMIN_KEY=...``). The caller's
    ``ORACLE_API_KEY`` is not passed on: the child answers without one."""
    return launch(port, log, _environment(cache_dir, chain, env))


def _environment(cache_dir: Path, chain: str, env: Mapping[str, str]) -> dict[str, str]:
    environ = dict(os.environ)
    environ.pop("ORACLE_API_KEY", None)
    environ.update(ORACLE_CHAIN=chain, ORACLE_CACHE_DIR=str(cache_dir), **env)
    return environ


def spawn_ready(
    cache_dir: Path,
    log: Path | IO[bytes] | int,
    chain: str = "cache,heuristic",
    env: Mapping[str, str] | None = None,
    *,
    log_path: Path | None = None,
    what: str = "the local oracle",
    timeout: float | None = None,
) -> tuple[subprocess.Popen[bytes], str]:
    """:func:`spawn` (``env`` its added settings) on a free loopback port, waited on until its
    own ``/ready`` answers 200 (:func:`~common.processes.start_on_free_port`: a start that
    loses its port to another process is made again on a fresh one); returns the process and
    its URL. ``log_path`` names the log in a failed start's
    :class:`~common.processes.StartError` (default ``log`` when it is a path); ``timeout``
    defaults to :data:`STARTUP_TIMEOUT`."""
    process, port = start_on_free_port(
        command,
        lambda port: http_ok(f"http://127.0.0.1:{port}/ready"),
        log,
        what=what,
        timeout=STARTUP_TIMEOUT if timeout is None else timeout,
        log_path=log_path,
        env=_environment(cache_dir, chain, env or {}),
    )
    return process, f"http://127.0.0.1:{port}"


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
    (:func:`~common.processes.die_with_parent`) unless ``with_parent`` is False: Linux ties that
    to the starting *thread*, so a child started from a pool's thread that ends first needs
    False."""
    return start(
        [*prefix, *command(port)],
        log,
        env=environ,
        cwd=cwd,
        end_with_parent=signal.SIGTERM if with_parent else None,
    )


#: [s] how long a starting oracle may take to be ready: one that loads a surrogate model imports
#: scikit-learn and skops first (about 7 s here, several times that on a loaded machine).
STARTUP_TIMEOUT = 120.0


@contextlib.contextmanager
def local_oracle(
    cache_dir: Path | None = None, chain: str = "cache,heuristic", **env: str
) -> Iterator[str]:
    """Start ``python -m oracle_service`` on a free loopback port; yields its URL.

    ``cache_dir`` defaults to a temporary directory (answers and jobs are then forgotten).
    A start that fails raises :class:`~common.processes.StartError` (a ``RuntimeError``) naming
    the oracle's log, ``cache_dir/oracle.log``, and quoting its end.
    """
    with contextlib.ExitStack() as stack:
        if cache_dir is None:
            cache_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="oracle-")))
        cache_dir.mkdir(parents=True, exist_ok=True)
        log_path = cache_dir / "oracle.log"
        process, url = spawn_ready(
            cache_dir, stack.enter_context(log_path.open("ab")), chain, env, log_path=log_path
        )
        try:
            yield url
        finally:
            stop(process)
