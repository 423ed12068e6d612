"""The teachers' OpenAI-compatible servers: the local model's (one already running, ``make
llm-server``, at a given URL; else one started here, :class:`fakes.local_llm.LocalLLM` on a free
port with its own venv, stopped at the end), and a fake one in this process for each
prompt-reading profile (``fakes.teacher``), which takes what llama-cpp-python's server takes."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import httpx

from benchmarks.local_llm.answers import Endpoint

LOCAL = "local"
FAKES = ("careful", "assertive")
TEACHERS = (LOCAL, *FAKES)
LLM_URL = "http://127.0.0.1:8080/v1"  # make llm-server's, at its default LLM_PORT
THREADS = 2  # the local server's threads: the two cores the cost estimates are for


def progress(line: str) -> None:
    """A progress line on stderr, with the time."""
    print(f"{time.strftime('%H:%M:%S')} {line}", file=sys.stderr, flush=True)


def served_model(base_url: str) -> str:
    """The first model ``GET {base_url}/models`` lists; ValueError when the server is not up."""
    try:
        response = httpx.get(base_url.rstrip("/") + "/models", timeout=10.0)
        response.raise_for_status()
        return str(response.json()["data"][0]["id"])
    except (httpx.HTTPError, KeyError, IndexError, ValueError) as exc:
        raise ValueError(
            f"no OpenAI-compatible server answers GET {base_url}/models ({exc}); start the local "
            "model with `make llm-server`, or pass --llm-url"
        ) from exc


@contextlib.contextmanager
def endpoints(
    names: Iterable[str],
    llm_url: str | None = None,
    llm_model: str | None = None,
    folder: Path = Path("runs/bench"),
) -> Iterator[dict[str, Endpoint]]:
    """name -> the server of each teacher of ``names`` (``local``: the one at ``llm_url``, whose
    model is ``llm_model`` or the first it lists, or with ``llm_url`` None one started here, its
    log in ``folder``; a profile of :data:`FAKES`: a fake started here)."""
    from common.processes import free_port
    from fakes import FakeOpenAI
    from fakes.local_llm import LocalLLM
    from fakes.teacher import PromptTeacher

    wanted = set(names)
    unknown = sorted(wanted - set(TEACHERS))
    if unknown:
        raise ValueError(f"unknown teachers {unknown}; expected some of {TEACHERS}")
    found: dict[str, Endpoint] = {}
    with contextlib.ExitStack() as stack:
        if LOCAL in wanted and llm_url is None:
            llm = LocalLLM(folder, free_port(), threads=THREADS)
            progress(f"starting the local model ({' '.join(llm.command()[1:])}) ...")
            try:
                stack.enter_context(llm)
            except (OSError, RuntimeError) as exc:
                raise ValueError(f"the local model did not start: {exc}") from exc
            found[LOCAL] = Endpoint(
                LOCAL, llm.base_url, llm.model_name, cpu_seconds=llm.cpu_seconds
            )
        elif LOCAL in wanted and llm_url is not None:
            found[LOCAL] = Endpoint(LOCAL, llm_url, llm_model or served_model(llm_url))
        for profile in (p for p in FAKES if p in wanted):
            fake = FakeOpenAI(
                answer=PromptTeacher(profile), server="llama-cpp-python", require_key=False
            )
            stack.enter_context(fake)
            found[profile] = Endpoint(profile, fake.base_url, f"fake-{profile}")
        yield found
