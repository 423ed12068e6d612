"""DQN steps/s with the LLM in the chain in asynchronous mode, against the in-process heuristic.

Two real oracles (``python -m oracle_service``), started here:

* **async**: chain ``cache,surrogate,claude,heuristic`` in ``async`` mode, the fake Claude of
  ``fakes`` answering after ``--latency`` seconds (1.5 s) with the prompt-reading teacher
  (``--profile assertive``), a surrogate loaded (fitted here on ``--labels`` free heuristic
  labels) at threshold 1.0, so every step is offered to the teacher's queue and answered at
  once by the surrogate's guess; unlimited budget, so the queue keeps the LLM busy all along;
* **heuristic**: chain ``cache,heuristic``, the offline default (the heuristic in the oracle's
  process).

The same training (``trainer.train``, thesis defaults, one env, ``--timesteps`` steps) against
each, as **interleaved pairs** (``benchmarks.training_throughput.interleaved``: both started
together, one stopped while the other runs, so both see the same minutes of the machine), seed
``r`` for both sides in round ``r``, which side goes first alternating. Reported: the per-round
ratio async / heuristic and its median over ``--rounds`` (at least 3)::

    .venv/bin/python -m benchmarks.async_throughput [--rounds 3] [--timesteps 1500]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from benchmarks._util import publish
from benchmarks.async_teacher.free_labels import heuristic_model
from benchmarks.training_throughput import _command, interleaved
from fakes import FakeAnthropic
from trainer.oracle_process import local_oracle


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--timesteps", type=int, default=1500, help="per run")
    parser.add_argument("--latency", type=float, default=1.5, help="[s] of the fake Claude")
    parser.add_argument("--profile", default="assertive")
    parser.add_argument("--labels", type=int, default=500, help="free labels of the surrogate")
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.rounds < 3:
        parser.error(f"--rounds must be at least 3 (the issue's method), got {args.rounds}")
    from fakes.teacher import PromptTeacher

    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-async-"))
    work.mkdir(parents=True, exist_ok=True)
    model = heuristic_model(work / "model.skops", args.labels, seed=100)
    ratios: list[float] = []
    rates: dict[str, list[float]] = {"async": [], "heuristic": []}
    with FakeAnthropic(answer=PromptTeacher(args.profile), latency=args.latency) as fake:
        with (
            local_oracle(
                work / "cache-async", "cache,surrogate,claude,heuristic", ORACLE_CHAIN_MODE="async",
                ANTHROPIC_API_KEY="sk-bench", ANTHROPIC_BASE_URL=fake.url,
                ORACLE_SURROGATE_PATH=str(model), ORACLE_SURROGATE_MIN_CONFIDENCE="1.0",
            ) as async_url,
            local_oracle(work / "cache-heuristic", "cache,heuristic") as heuristic_url,
        ):  # fmt: skip
            urls = {"async": async_url, "heuristic": heuristic_url}
            for r in range(args.rounds):
                order = ("async", "heuristic") if r % 2 == 0 else ("heuristic", "async")
                outs = {name: work / f"round{r}" / name for name in order}
                shaped = ["--shaping", "oracle", "--n-envs", "1"]
                commands = {
                    name: _command(shaped, args.timesteps, urls[name], outs[name], seed=r)
                    for name in order
                }
                got = interleaved(commands, outs)
                ratios.append(round(got["async"] / got["heuristic"], 3))
                for name in rates:
                    rates[name].append(got[name])
                print(
                    f"  round {r} (seed {r}): async {got['async']:.1f} / heuristic "
                    f"{got['heuristic']:.1f} steps/s = {ratios[-1]:.3f}",
                    file=sys.stderr,
                )
        calls = fake.calls
    result: dict[str, Any] = {
        "async_over_heuristic": round(statistics.median(ratios), 3),
        "async_over_heuristic_by_round": ratios,
        "steps_per_s_by_round": rates,
        "llm_calls_during_the_async_runs": calls,
        "latency_s": args.latency,
        "timesteps": args.timesteps,
        "rounds": args.rounds,
    }
    publish(
        "async_throughput",
        result,
        f"async mode with a {args.latency} s LLM: {result['async_over_heuristic']:.3f}x the "
        f"steps/s of the in-process heuristic chain (median of {args.rounds} interleaved rounds, "
        f"range {min(ratios):.3f}-{max(ratios):.3f}); {calls} LLM calls made meanwhile",
        args.json,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
