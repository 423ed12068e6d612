"""Processes the tests start: a free loopback port, and the oracle as ``python -m oracle_service``.

The port and the launch are the trainer's own (``free_port``, ``launch`` and ``stop`` of
:mod:`trainer.oracle_process`, which the demo, the command-line tools and the benchmarks start
their oracles with); :class:`OracleProcess` adds what a test needs on top: an environment
cleaned of the caller's keys and chain, a log file to show when the start fails, the key to ask
``/ready`` with, and a SIGKILL.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx

from trainer.oracle_process import STARTUP_TIMEOUT, free_port, launch, stop

ROOT = Path(__file__).resolve().parents[2]

#: Settings of the caller's environment a test oracle never inherits: it gets them from the test
#: or not at all (a developer's own key or chain would change what the test sees).
NOT_INHERITED = ("ORACLE_API_KEY", "ORACLE_ADMIN_KEY", "ANTHROPIC_API_KEY", "ORACLE_CHAIN")

__all__ = ["NOT_INHERITED", "ROOT", "OracleProcess", "free_port", "running_oracle"]


class OracleProcess:
    """``python -m oracle_service`` on a free loopback port, with its own environment, started
    through ``launcher`` (a command prefix, e.g. ``unshare --pid --fork``) when one is given."""

    def __init__(self, env: dict[str, str], log_path: Path, launcher: tuple[str, ...] = ()) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = env
        self.log_path = log_path
        self.launcher = launcher
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, timeout: float = STARTUP_TIMEOUT) -> OracleProcess:
        environ = {k: v for k, v in os.environ.items() if k not in NOT_INHERITED}
        environ.update(self.env)
        with self.log_path.open("ab") as log:
            # Not tied to the starting thread: tests start replicas from pools' threads.
            self.proc = launch(
                self.port, log, environ, prefix=self.launcher, cwd=ROOT, with_parent=False
            )
        headers = {"X-API-Key": self.env["ORACLE_API_KEY"]} if "ORACLE_API_KEY" in self.env else {}
        deadline = time.monotonic() + timeout
        # One client for every poll: httpx.get makes a client (its SSL context) each time, about
        # 45 ms of CPU, against 1 ms on one client; 20 polls a second while the oracle starts.
        with httpx.Client(headers=headers, timeout=1) as http:
            while time.monotonic() < deadline:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"oracle exited with {self.proc.returncode}:\n{self.log()}")
                try:
                    if http.get(self.url + "/ready").status_code == 200:
                        return self
                except httpx.TransportError:
                    pass
                time.sleep(0.05)
        self.stop(sig="kill")  # not left running behind the test that gave up on it
        raise RuntimeError(f"oracle not ready after {timeout}s:\n{self.log()}")

    def stop(self, sig: str = "term") -> None:
        """SIGTERM (a clean shutdown; SIGKILL after 15 s), or ``sig="kill"``: SIGKILL at once."""
        if self.proc is None or self.proc.poll() is not None:
            return
        if sig == "kill":
            self.proc.kill()
            self.proc.wait()
        else:
            stop(self.proc, timeout=15)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:]


@contextlib.contextmanager
def running_oracle(directory: Path, **env: str) -> Iterator[OracleProcess]:
    """An :class:`OracleProcess` with its cache and log in ``directory`` (the chain
    ``cache,heuristic`` unless ``env`` names one), started, and stopped on exit: for a module's
    fixture that shares one oracle among its tests."""
    env = {"ORACLE_CACHE_DIR": str(directory), "ORACLE_CHAIN": "cache,heuristic", **env}
    process = OracleProcess(env, directory / "oracle.log").start()
    try:
        yield process
    finally:
        process.stop()
