"""Real servers the tests start themselves: Debian's ``redis-server`` and ``nginx``, and the local
LLM (llama-cpp-python's server on the shipped SmolLM2-135M weights, :mod:`fakes.local_llm`).

``make test`` installs them (its ``servers-tool`` and ``llm-tool`` steps). Each test starts its
own Redis or nginx on a free loopback port in the test's temporary directory and stops it
afterwards (the ``redis_server`` fixture of ``tests/conftest.py``, or :class:`RedisServer` where
a test owns and kills it), so tests never share one; the local LLM, which holds no state between
calls but its prompt cache, is one per module (the ``local_llm`` fixture). On a machine without
the binary the test fails under CI (``CI=true``: the install step is broken) and is skipped
elsewhere, saying what to install.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import pytest

from fakes.local_llm import LocalLLM, why_missing
from fakes.servers import SEARCH, Balancer, RedisProcess
from tests.helpers.processes import free_port

__all__ = ["RedisServer", "need_binary", "need_local_llm", "nginx_balancer"]


def need_binary(name: str, *extra: str) -> str:
    """The path of ``name`` (looked up on PATH and in ``extra`` directories), or skip/fail."""
    found = shutil.which(name) or next(
        (str(Path(d) / name) for d in extra if (Path(d) / name).exists()), None
    )
    if found is None:
        why = f"{name} is not installed (Debian: apt-get install {name}; `make test` does it)"
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    return found


class RedisServer(RedisProcess):
    """``fakes.servers``' ``redis-server`` (append-only file fsynced on every write, as compose)
    on a free port, found or skipped/failed by :func:`need_binary`, and killable for the tests
    that own it (``kill()``: what the append-only file holds is all that survives)."""

    def __init__(self, directory: Path) -> None:
        binary = need_binary("redis-server", "/usr/sbin", "/usr/bin")
        super().__init__(directory, free_port(), binary)

    def restart(self) -> RedisServer:
        """Start again on the same port and directory (the append-only file is replayed)."""
        self.stop()
        self.start()
        return self


def nginx_balancer(upstreams: list[str], directory: Path, **options: Any) -> Balancer:
    """The repository's nginx balancer (:class:`fakes.servers.Balancer`, ``options`` its keywords)
    on a free port in front of ``upstreams``, nginx found or skipped/failed by
    :func:`need_binary`; not started yet."""
    nginx = need_binary("nginx", *SEARCH)
    return Balancer(upstreams, directory, free_port(), binary=nginx, **options)


def need_local_llm(directory: Path) -> LocalLLM:
    """The local LLM (:class:`fakes.local_llm.LocalLLM`) on a free port, its log in
    ``directory``, not started yet; skipped, or failed under CI, where ``make llm-tool`` has not
    installed it (``.venv-llm``, or ``$LLM_VENV``).

    On one thread: the suite keeps both cores busy, and llama.cpp's threads wait for each other
    at every step by spinning, so two of them on a loaded machine spend several times the CPU
    of one (measured here, the teaching study running: over 20 s of CPU for a new prompt that
    one thread evaluated in 7.6 s)."""
    why = why_missing()
    if why is not None:
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    return LocalLLM(directory, free_port(), threads=1)
