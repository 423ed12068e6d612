"""``python -m benchmarks.llm_calls``: the command (see the package docstring)."""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

from benchmarks._util import free_port, save_result, wait_ready
from benchmarks.llm_calls import __doc__ as DESCRIPTION
from benchmarks.llm_calls.phases import ADMIN_KEY, run
from benchmarks.llm_calls.report import plot, report
from benchmarks.llm_calls.teacher import NoisyTeacher
from fakes import FakeAnthropic
from trainer.oracle_process import spawn

MODEL = "claude-sonnet-5-5"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.llm_calls", description=DESCRIPTION.split("\n\n")[0]
    )
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--calls", type=int, default=1000, help="the LLM call budget of the run")
    parser.add_argument("--bootstrap", type=int, default=400, help="of the budget, labeled first")
    parser.add_argument("--refit-every", type=int, default=10_000, help="[steps]")
    parser.add_argument("--min-confidence", type=float, default=0.8)
    parser.add_argument("--latency", type=float, default=1.5, help="[s] of the fake LLM")
    parser.add_argument("--noise", type=float, default=0.10, help="share of answers replaced")
    parser.add_argument("--baseline-steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workdir", type=Path, default=None, help="default: a new temp dir")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--plot", type=Path, default=None, help="who answered, per window (PNG)")
    parser.add_argument("--replot", type=Path, default=None, help="only plot this result file")
    args = parser.parse_args(argv)
    if args.replot is not None:
        target = args.plot or args.replot.with_suffix(".png")
        out = plot(json.loads(args.replot.read_text()), target)
        print(f"plot: {out}")
        return 0
    if not 0 < args.bootstrap < args.calls:
        parser.error("--bootstrap must be positive and below --calls")
    if args.timesteps < args.refit_every:
        parser.error("--timesteps must be at least --refit-every")

    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-calls-"))
    work.mkdir(parents=True, exist_ok=True)
    cache_dir = work / "cache"
    teacher = NoisyTeacher(args.noise, seed=args.seed)
    fake = FakeAnthropic(answer=teacher, latency=args.latency, seed=args.seed)
    result: dict[str, Any] = {"args": {k: str(v) for k, v in vars(args).items()}}
    with fake:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        server = spawn(
            port, cache_dir, (work / "oracle.log").open("wb"), "cache,surrogate,claude",
            ORACLE_ADMIN_KEY=ADMIN_KEY, ANTHROPIC_API_KEY="sk-bench", ANTHROPIC_BASE_URL=fake.url,
            ORACLE_CLAUDE_MODEL=MODEL, ORACLE_LLM_CONCURRENCY="8",
            ORACLE_BUDGET_CALLS=str(args.bootstrap),
        )  # fmt: skip
        try:
            wait_ready(url)
            result.update(run(args, work, url, cache_dir, teacher, fake))
        finally:
            server.terminate()
            server.wait(timeout=30)
    result["unregistered_prompts"] = teacher.unknown
    report(result)
    save_result("llm_calls", result, args.json)
    if "windows" in result:
        print(f"plot: {plot(result, args.plot or work / 'llm_calls.png')}")
    print(f"work files (oracle log, models, runs): {work}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
