"""A stand-in for bench-calls's recorded steps, for :mod:`benchmarks.async_teacher.what_if`
when bench-calls's own run is not on this machine: the states of another training shaped by
the same teacher, taken from its oracle's distillation log.

The study's ``rl+llm`` arm (``studies/async_teacher.toml``) asks the ``assertive`` teacher at
every step through one oracle, whose distillation log (``llm-answers.jsonl``) then holds every
state its runs visited, in order, one line per teacher call: the runs one after the other (one
``rl+llm`` run trains at a time), less the few steps the cache answered (a prompt met again).
The first ``--steps`` lines become a what_if work directory: ``steps/`` (the step log, the
teacher's answer as the one served, so its "measured" agreement is 1 by construction and says
nothing), ``bootstrap/bootstrap.parquet`` (``--bootstrap``: a bootstrap of teacher labels,
the study's ``rl+async`` runs' are bench-calls's recipe; bench-calls's work directory has the
study's layout), and ``args.json`` with bench-calls's settings::

    study=runs/studies/async_teacher/oracles
    .venv/bin/python -m benchmarks.async_teacher.proxy --steps 99924 \\
        --log $study/rl-llm/distill/llm-answers.jsonl \\
        --bootstrap $study/highway-rl-async-s0/bootstrap/bootstrap.parquet
    .venv/bin/python -m benchmarks.async_teacher.what_if --workdir runs/bench/async_teacher-proxy

These are not bench-calls's states: two 50,000-step runs back to back start from an untrained
policy twice, and their policies learned from the teacher at every step, not from stand-ins.
The scenarios' figures compare levers with one another on one set of training states; the
``as run`` scenario is their baseline, not a measurement of bench-calls.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

DEFAULTS = {"timesteps": 100_000, "profile": "assertive", "seed": 0, "model": "xgb"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--log", type=Path, required=True, help="an oracle's llm-answers.jsonl")
    parser.add_argument("--bootstrap", type=Path, required=True, help="a bootstrap.parquet")
    parser.add_argument("--steps", type=int, default=DEFAULTS["timesteps"])
    parser.add_argument("--out", type=Path, default=Path("runs/bench/async_teacher-proxy"))
    parser.add_argument("--profile", default=DEFAULTS["profile"], help="the log's teacher")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    for path in (args.log, args.bootstrap):
        if not path.is_file():
            parser.error(f"no file at {path}")
    # Made beside --out and put in its place only when whole: a bad log keeps the old one.
    partial = args.out.with_name(f"{args.out.name}.partial")
    if partial.exists():
        shutil.rmtree(partial)
    try:
        steps = _write(args, partial, parser)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    if args.out.exists():
        shutil.rmtree(args.out)
    partial.rename(args.out)
    print(f"{steps:,} steps of {args.log} -> {args.out}")
    return 0


def _write(args: argparse.Namespace, out: Path, parser: argparse.ArgumentParser) -> int:
    """The work directory at ``out``; how many steps it holds."""
    from benchmarks.async_teacher import record

    log = record.StepLog(out / "steps", flush_every=10_000)
    with args.log.open(encoding="utf-8") as lines:
        for number, line in enumerate(lines, 1):
            if log.step >= args.steps:
                break
            try:
                row = json.loads(line)
                body, action = row["observation"], int(row["action"])
            except (ValueError, KeyError, TypeError) as exc:
                parser.error(f"{args.log}:{number} is not a distillation log line: {exc}")
            log.add(body, {"action": action, "source": "claude", "deferred": False})
    log.close()
    if log.step < args.steps:
        print(f"note: {args.log} holds {log.step:,} steps, fewer than --steps {args.steps:,}",
              file=sys.stderr)  # fmt: skip
    (out / "bootstrap").mkdir(exist_ok=True)
    shutil.copyfile(args.bootstrap, out / "bootstrap" / "bootstrap.parquet")
    states = (f"a stand-in: the first {log.step:,} states of {args.log} (another training's, "
              "shaped by the teacher at every step)")  # fmt: skip
    settings = {**DEFAULTS, "timesteps": log.step, "profile": args.profile, "proxy": True,
                "states": states}  # fmt: skip
    (out / "args.json").write_text(json.dumps(settings, indent=2))
    return log.step


if __name__ == "__main__":
    raise SystemExit(main())
