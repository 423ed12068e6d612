"""The teacher of a study, and the fake one that stands in for an LLM offline.

``teacher`` in a study file is an oracle link that teaches (``heuristic``; ``claude`` or
``openai``, with their keys) or ``fake:<profile>``: the **offline stand-in for a real LLM**,
:mod:`fakes.teacher`'s prompt-reading teacher (profile ``careful`` or ``assertive``) behind a fake
Anthropic Messages API on loopback. It decides from the prompt text alone, as an LLM does, and
answers after a stated latency. With it the study starts one ``python -m fakes.teacher`` server
per latency it needs (:func:`fake_servers`; ``teacher_latency_s``, default 0, for every oracle
but the ``rl+async`` runs', which use ``[async] latency_s``) and points the oracles' ``claude``
link at it (:func:`oracle_env`: ``ANTHROPIC_BASE_URL`` and a test key). No money is spent and
no network is used; the ledger still counts every call and prices it as a Claude call.

The fake is started as a process (``python -m``), never imported: ``trainer`` does not import
``fakes``.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path

from common.processes import StartError, listening, start_on_free_port, stop
from trainer.study.errors import StudyError

log = logging.getLogger(__name__)

LLM_LINKS = ("claude", "openai")  # the oracle links that ask an LLM; a teacher is one,
FAKE = "fake:"  # "fake:<profile>": fakes.teacher behind the claude link
FAKE_PROFILES = ("careful", "assertive")  # fakes.teacher.PROFILES (a test keeps them equal)
FAKE_API_KEY = "sk-fake-teacher"  # any non-empty key: the fake accepts it, nothing is billed
START_TIMEOUT_S = 60.0  # [s] for a fake teacher server to listen


def oracle_env(url: str) -> dict[str, str]:
    """The settings that point an oracle's ``claude`` link at the fake teacher at ``url``
    (``ORACLE_CLAUDE_MODEL`` stays the oracle's default, as the ledger prices it)."""
    return {"ANTHROPIC_BASE_URL": url, "ANTHROPIC_API_KEY": FAKE_API_KEY}


@contextlib.contextmanager
def fake_servers(
    profile: str, latencies: Iterable[float], folder: Path
) -> Iterator[dict[float, str]]:
    """``python -m fakes.teacher --profile <profile> --latency <s>`` on a free loopback port for
    each of ``latencies`` (its log ``folder/fake-teacher-<s>s.log``); yields latency -> URL;
    stops them all on exit (and they end with this process if it is killed)."""
    if profile not in FAKE_PROFILES:
        raise StudyError(f"fake teacher profile {profile!r}: choose among {list(FAKE_PROFILES)}")
    folder.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        urls: dict[float, str] = {}
        for latency in sorted(set(latencies)):
            log_path = folder / f"fake-teacher-{latency:g}s.log"

            def command(port: int, latency: float = latency) -> list[str]:
                return [sys.executable, "-m", "fakes.teacher", "--profile", profile,
                        "--port", str(port), "--latency", f"{latency:g}"]  # fmt: skip

            try:
                process, port = start_on_free_port(command, listening, log_path,
                                                   what="the fake teacher",
                                                   timeout=START_TIMEOUT_S, poll=0.1)  # fmt: skip
            except StartError as exc:
                raise StudyError(str(exc)) from None
            stack.callback(stop, process)
            urls[latency] = f"http://127.0.0.1:{port}"
            log.info("fake teacher %s at %g s latency: %s (log %s)",
                     profile, latency, urls[latency], log_path)  # fmt: skip
        yield urls


@contextlib.contextmanager
def teacher_env(
    profile: str | None, latencies: Iterable[float], folder: Path
) -> Iterator[dict[float, dict[str, str]]]:
    """latency -> the settings an oracle needs to ask the study's teacher at that latency: a
    fake teacher's server (:func:`fake_servers`, ``profile`` given) or, for a real or the
    heuristic teacher (``profile`` None), nothing beyond the caller's own environment."""
    wanted = sorted(set(latencies))
    if profile is None or not wanted:
        yield {latency: {} for latency in wanted}
        return
    with fake_servers(profile, wanted, folder) as urls:
        yield {latency: oracle_env(url) for latency, url in urls.items()}
