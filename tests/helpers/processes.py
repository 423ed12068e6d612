"""Processes the tests start: a free loopback port, and the oracle as ``python -m oracle_service``.

The port and the launch are the project's one launcher (:mod:`common.processes`: ``free_port``
and :class:`~common.processes.ServerProcess`, which the trainer's oracles, the fakes' real
servers and the local LLM are started with) and the trainer's oracle command
(:func:`trainer.oracle_process.command`); :class:`OracleProcess` adds what a test needs on top:
an environment cleaned of the caller's keys and chain, the key to ask ``/ready`` with, and a
SIGKILL.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from common.processes import ServerProcess, free_port, http_ok
from trainer.oracle_process import STARTUP_TIMEOUT, command

ROOT = Path(__file__).resolve().parents[2]

#: Settings of the caller's environment a test oracle never inherits: it gets them from the test
#: or not at all (a developer's own key or chain would change what the test sees).
NOT_INHERITED = ("ORACLE_API_KEY", "ORACLE_ADMIN_KEY", "ANTHROPIC_API_KEY", "ORACLE_CHAIN")

__all__ = ["NOT_INHERITED", "ROOT", "OracleProcess", "free_port", "running_oracle"]


class OracleProcess(ServerProcess):
    """``python -m oracle_service`` on a free loopback port, with its own environment, started
    through ``launcher`` (a command prefix, e.g. ``unshare --pid --fork``) when one is given."""

    what = "the oracle"
    startup_timeout = STARTUP_TIMEOUT
    stop_timeout = 15.0
    cwd = ROOT

    def __init__(
        self,
        env: dict[str, str],
        log_path: Path,
        launcher: tuple[str, ...] = (),
        port: int | None = None,
    ) -> None:
        # Not tied to the starting thread: tests start replicas from pools' threads.
        super().__init__(log_path, end_with_parent=None)
        # A port of its own moves when another process takes it before the oracle binds it; a
        # port given (another oracle's, to come back on) stays.
        self.port: int = free_port() if port is None else port
        self.movable = port is None
        self.env = env
        self.launcher = launcher

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def command(self) -> list[str]:
        return [*self.launcher, *command(self.port)]

    def environment(self) -> dict[str, str]:
        environ = {k: v for k, v in os.environ.items() if k not in NOT_INHERITED}
        return {**environ, **self.env}

    def answers(self) -> bool:
        headers = {"X-API-Key": self.env["ORACLE_API_KEY"]} if "ORACLE_API_KEY" in self.env else {}
        return http_ok(self.url + "/ready", headers)

    def stop(self, timeout: float | None = None, sig: str = "term") -> None:
        """SIGTERM (a clean shutdown; SIGKILL after 15 s), or ``sig="kill"``: SIGKILL at once."""
        if sig == "kill":
            self.kill()
        else:
            super().stop(timeout)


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
