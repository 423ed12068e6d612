"""``python -m fakes.teacher``: a fake Claude whose answers come from :class:`PromptTeacher`.

Serves the Messages API of :class:`fakes.FakeAnthropic` on ``127.0.0.1:--port`` (0: a free port,
printed on the first line of stdout as ``listening on http://127.0.0.1:<port>``), answering after
``--latency`` seconds with the prompt-reading teacher of ``--profile``, until SIGTERM or SIGINT.
On the way out it prints the calls it answered. It is the offline stand-in for a real LLM (the
study's ``teacher = "fake:<profile>"``); point the oracle at it with ``ANTHROPIC_BASE_URL``::

    python -m fakes.teacher --profile assertive --port 8100 --latency 1.5
"""

from __future__ import annotations

import argparse
import signal
import threading

from fakes.anthropic import FakeAnthropic
from fakes.teacher import PROFILES, PromptTeacher


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fakes.teacher", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--profile", choices=sorted(PROFILES), default="careful")
    parser.add_argument("--port", type=int, default=0, help="0: a free port")
    parser.add_argument("--latency", type=float, default=0.0, help="[s] before each answer")
    args = parser.parse_args(argv)
    if not 0 <= args.port <= 65535:
        parser.error(f"--port must be in 0..65535, got {args.port}")
    if args.latency < 0:
        parser.error(f"--latency must be >= 0, got {args.latency}")
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    fake = FakeAnthropic(answer=PromptTeacher(args.profile), latency=args.latency)
    try:
        fake.start(port=args.port)
    except OSError as exc:
        parser.error(f"cannot listen on 127.0.0.1:{args.port}: {exc}")
    print(f"listening on {fake.url} ({PromptTeacher(args.profile)!r}, latency {args.latency:g} s)",
          flush=True)  # fmt: skip
    try:
        done.wait()
    finally:
        fake.stop()
    print(f"answered {fake.ok_calls} of {fake.calls} calls; usage {fake.usage}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
