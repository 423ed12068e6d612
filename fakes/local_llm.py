"""A real language model on loopback, not a fake: llama-cpp-python's OpenAI-compatible server on
the shipped SmolLM2-135M weights (``scripts/llm_server.py``), for the tests, the benchmarks and
the studies alike (the benchmarks may not import the tests).

The server runs in a virtual environment of its own, ``.venv-llm`` (``make llm-server`` makes it
with ``scripts/install_llm.sh``), never in the oracle's: llama-cpp-python's server extras bring
their own FastAPI, Starlette, uvicorn and pydantic-settings ranges. This module only starts the
process and talks HTTP to it, with the standard library; it imports nothing of the server.

    with LocalLLM(directory, free_port()) as llm:            # loads in about a second
        env = llm.oracle_env("json_object")                  # OPENAI_BASE_URL=..., the model, mode

SmolLM2-135M is a weak driver that reads the prompt: held to the five action names
(``ORACLE_LLM_STRUCTURED=json_object``) it answers one in 0.1-0.5 s once the prompt's static part
is cached; left free it mostly echoes the prompt.
"""

from __future__ import annotations

import json
import os
import signal
import urllib.request
from pathlib import Path
from typing import Any, Self

from common.processes import ServerProcess, cpu_seconds

ROOT = Path(__file__).resolve().parent.parent
SERVER_SCRIPT = ROOT / "scripts" / "llm_server.py"
#: The server's own virtual environment, and the stamp ``make`` leaves when it is complete.
VENV = ROOT / ".venv-llm"
STAMP_NAME = ".installed"
#: The name the server lists for the shipped weights (it answers any name with its one model).
MODEL_NAME = "smollm2"
#: [s] how long a start may take: importing llama_cpp and loading 98 MB of weights, about 2 s
#: idle, many times that on a loaded machine.
STARTUP_TIMEOUT = 120.0

__all__ = ["MODEL_NAME", "STARTUP_TIMEOUT", "VENV", "LocalLLM", "server_python", "why_missing"]


def server_python(venv: Path | None = None) -> Path:
    """The server's Python: ``venv`` (default: ``$LLM_VENV``, else the repository's
    ``.venv-llm``) ``/bin/python``."""
    root = venv if venv is not None else Path(os.environ.get("LLM_VENV") or VENV)
    return root / "bin" / "python"


def why_missing(venv: Path | None = None) -> str | None:
    """Why the local model cannot start here (its venv missing or half made), or None."""
    python = server_python(venv)
    if not python.exists():
        return f"the local LLM is not installed ({python} missing): run `make llm-server`"
    stamp = python.parent.parent / STAMP_NAME
    if not stamp.exists():
        return f"the local LLM's install did not finish ({stamp} missing): run `make llm-server`"
    return None


class LocalLLM(ServerProcess):
    """``scripts/llm_server.py`` on ``127.0.0.1:port`` with the server's own Python, its log in
    ``directory``; ``model`` a GGUF file of one's own (default: the shipped weights).
    ``start()`` then ``stop()``, or a ``with`` block; ``kill()`` for the tests that crash it.

    Started by the project's one launcher (:class:`common.processes.ServerProcess`), and
    SIGKILLed when the process that started it dies, even by SIGKILL, so that a crashed test run
    or benchmark leaves no server holding 100 MB, a port and, mid-call, the CPU (SIGKILL:
    uvicorn's SIGTERM waits for the call in progress, and the server holds nothing that a clean
    stop would keep). Linux ties this to the starting thread: start the server from a thread
    that outlives it."""

    what = "the local LLM"
    startup_timeout = STARTUP_TIMEOUT
    poll = 0.1

    def __init__(
        self,
        directory: Path,
        port: int,
        *,
        model: Path | None = None,
        python: Path | None = None,
        threads: int = 2,
        n_ctx: int = 2048,
    ) -> None:
        if threads < 1:
            raise ValueError(f"threads must be at least 1, not {threads}")
        self.directory = Path(directory)
        self.port: int = port  # a fresh one when another process takes it first (start)
        self.model = model
        self.python = python if python is not None else server_python()
        self.threads = threads
        self.n_ctx = n_ctx
        self.model_name = MODEL_NAME if model is None else Path(model).stem
        super().__init__(self.directory / "llm-server.log", end_with_parent=signal.SIGKILL)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def base_url(self) -> str:
        """``OPENAI_BASE_URL``."""
        return f"{self.url}/v1"

    def command(self) -> list[str]:
        cmd = [
            str(self.python), str(SERVER_SCRIPT),
            "--host", "127.0.0.1", "--port", str(self.port),
            "--threads", str(self.threads), "--n-ctx", str(self.n_ctx),
            "--alias", self.model_name,
        ]  # fmt: skip
        if self.model is not None:
            cmd += ["--model", str(self.model)]
        return cmd

    def start(self, timeout: float | None = None) -> Self:
        """Start the server and wait until ``/v1/models`` lists its model:
        :class:`~common.processes.StartError` (a RuntimeError) with the log's end when it exits
        or does not answer within ``timeout`` seconds (default :data:`STARTUP_TIMEOUT`);
        FileNotFoundError saying what to run when the server's Python is not installed."""
        if not self.python.exists():
            raise FileNotFoundError(why_missing(self.python.parent.parent) or str(self.python))
        return super().start(timeout)

    def answers(self) -> bool:
        try:
            return self.model_name in self.models()
        except (OSError, ValueError):  # not listening yet (URLError is an OSError), half an answer
            return False

    def get(self, path: str, timeout: float = 2.0) -> Any:
        """``GET path`` (``/v1/models``) decoded from JSON."""
        with urllib.request.urlopen(self.url + path, timeout=timeout) as response:
            return json.load(response)

    def models(self) -> list[str]:
        """The model names the server lists on ``/v1/models``."""
        return [m["id"] for m in self.get("/v1/models").get("data", [])]

    def cpu_seconds(self) -> float:
        """The server's CPU time so far (user + system, Linux ``/proc``): 0 when not running.
        Rises while it evaluates a prompt or writes an answer, so a caller can tell a call is
        in flight."""
        if not self.running() or self.proc is None:
            return 0.0
        return cpu_seconds(self.proc.pid) or 0.0

    def oracle_env(self, structured: str = "json_object") -> dict[str, str]:
        """The environment of an oracle whose ``openai`` link asks this server, held to the
        five action names by ``structured`` (``off`` for a free answer)."""
        return {
            "OPENAI_BASE_URL": self.base_url,
            "OPENAI_API_KEY": "not-needed",
            "ORACLE_OPENAI_MODEL": self.model_name,
            "ORACLE_LLM_STRUCTURED": structured,
        }
