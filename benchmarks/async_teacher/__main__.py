"""``python -m benchmarks.async_teacher``: the command (see the package docstring)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks._util import save_result
from benchmarks.async_teacher import __doc__ as DESCRIPTION
from benchmarks.async_teacher import free_labels, phases, record, score
from common.files import write_atomically
from fakes import FakeAnthropic
from trainer.study import async_run
from trainer.study.errors import StudyError

ROOT = Path(__file__).resolve().parents[2]


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.async_teacher", description=DESCRIPTION.split("\n\n")[0]
    )
    p.add_argument("--profile", default="assertive", help="the prompt-reading teacher's style")
    p.add_argument("--timesteps", type=int, default=100_000)
    p.add_argument("--calls", type=int, default=1000, help="LLM call budget, bootstrap included")
    p.add_argument("--bootstrap", type=int, default=300, help="of the budget, labeled first")
    p.add_argument("--tranche-every", type=int, default=1000, help="[steps] budget pacing")
    p.add_argument(
        "--pace", type=float, default=0.25,
        help="the calls after the bootstrap are spread over this share of the run, from its "
        "start (1: all of it; 0.25, the first quarter: what_if's best pace at 1,000 calls)",
    )  # fmt: skip
    p.add_argument("--latency", type=float, default=1.5, help="[s] of the fake Claude")
    p.add_argument("--mode", choices=("async", "sync"), default="async")
    p.add_argument(
        "--min-confidence", type=float, default=1.0,
        help="the surrogate's threshold: below it a step is offered to the teacher's queue",
    )  # fmt: skip
    p.add_argument("--distill-every", type=int, default=100, help="[labels] per distiller round")
    p.add_argument("--model", default="xgb", help="the distiller's surrogate.fit --model")
    p.add_argument("--no-distiller", action="store_true", help="train on the first model only")
    p.add_argument("--free-labels", type=int, default=3000, help="heuristic labels, baseline 1")
    p.add_argument("--no-replay", action="store_true", help="skip baseline 2 (a replay)")
    p.add_argument(
        "--replay-speed", type=float, default=3.0,
        help="baseline 2 replays the recorded run this many times faster, against a teacher "
        "as much faster (same requests per call; the pace is per step)",
    )  # fmt: skip
    p.add_argument("--checkpoint-every", type=int, default=10_000, help="[steps]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--workdir", type=Path, default=ROOT / "runs" / "bench" / "async_teacher",
        help="work directory; a rerun with the same one resumes",
    )  # fmt: skip
    p.add_argument("--json", type=Path, default=None, help="also write the result here")
    args = p.parse_args(argv)
    if not 0 < args.bootstrap < args.calls:
        p.error("--bootstrap must be positive and below --calls")
    if args.timesteps < args.tranche_every:
        p.error("--timesteps must be at least --tranche-every")
    if not 0.0 < args.pace <= 1.0:
        p.error(f"--pace must be in (0, 1], got {args.pace}")
    if args.timesteps * args.pace < args.tranche_every:
        p.error("--timesteps × --pace must be at least --tranche-every")
    if args.replay_speed <= 0:
        p.error(f"--replay-speed must be positive, got {args.replay_speed}")
    if not 0.0 <= args.min_confidence <= 1.0:
        p.error(f"--min-confidence must be in [0, 1], got {args.min_confidence}")
    from fakes.teacher import PROFILES

    if args.profile not in PROFILES:
        p.error(f"--profile: choose among {', '.join(PROFILES)}, got {args.profile!r}")
    try:
        phases.job(args)  # the study's checks of an rl+async run's settings
    except StudyError as exc:
        p.error(str(exc))
    return args


def timed(work: Path, name: str, seconds: float, add: bool = True) -> dict[str, float]:
    """Add ``seconds`` to phase ``name`` in ``timing.json`` (kept across resumes), or with
    ``add=False`` set it."""
    path = work / "timing.json"
    timing = json.loads(path.read_text()) if path.exists() else {}
    timing[name] = round((timing.get(name, 0.0) if add else 0.0) + seconds, 1)
    path.write_text(json.dumps(timing, indent=2))
    return timing


def training_time(work: Path, this_start_s: float) -> dict[str, float]:
    """Set ``training_s``: the step log's clock (:func:`record.elapsed`), which runs on across
    a stop and a resume that this start's time alone would not count; this start's where
    longer (a start that recorded nothing)."""
    spent = max(this_start_s, record.elapsed(work / "steps"))
    return timed(work, "training_s", spent, add=False)


def distiller_rounds(work: Path) -> dict[str, Any]:
    path = work / "distiller" / "decisions.jsonl"
    rounds = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    fits = [r["fit_seconds"] for r in rounds if r.get("fit_seconds") is not None]
    return {
        "rounds": len(rounds),
        "swaps": sum(r.get("decision") == "swapped" for r in rounds),
        "fit_seconds_total": round(sum(fits), 1),
        "last": rounds[-1] if rounds else None,
    }


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    from fakes.teacher import PromptTeacher

    work = args.workdir
    work.mkdir(parents=True, exist_ok=True)
    (work / "args.json").write_text(json.dumps({k: str(v) for k, v in vars(args).items()}))
    run = phases.job(args)
    fake = FakeAnthropic(answer=PromptTeacher(args.profile), latency=args.latency, seed=args.seed)
    with fake:
        with phases.oracle(run.cache, fake, args, async_run.served_model(run)) as url:
            started = time.monotonic()
            had_bootstrap = (run.boot / "bootstrap.json").exists()
            bootstrap_calls = phases.bootstrap(run, url)
            if not had_bootstrap:
                timed(work, "bootstrap_s", time.monotonic() - started)
            started = time.monotonic()
            had_model = (work / "first_model.json").exists()
            first = phases.first_model(run, url)
            if not had_model:
                timed(work, "first_model_s", time.monotonic() - started)
            started = time.monotonic()
            progress = phases.train(run, url, args, bootstrap_calls)
            timing = training_time(work, time.monotonic() - started)
            budget = phases.admin(url).budget()
        frame = record.read(work / "steps")
        print(f"scoring {len(frame):,} steps against the teacher ...", file=sys.stderr)
        truth = score.teacher_actions(frame["observation"], score.prompt_teacher(args.profile))
        result: dict[str, Any] = {
            "args": {k: str(v) for k, v in vars(args).items()},
            "teacher": f"PromptTeacher({args.profile!r}) behind the fake Claude, "
            f"{args.latency} s latency",
            "main": score.breakdown(frame, truth),
            "llm_calls": budget["calls"],
            "bootstrap_calls": bootstrap_calls,
            "budget": budget,  # the ledger (exact); its "queue" is this process's alone
            "queue": phases.queue_counters(work),  # summed over the training's starts
            "progress": progress,
            "distiller": distiller_rounds(work),
            "timing_s": timing,
        }
        result["total_wall_s"] = round(sum(timing.values()), 1)
        # A pause of the run (SIGSTOP, for a quiet box) is on the step log's clock: said apart.
        result["paused_s"] = round(record.paused(frame["t"]), 1)
        result["total_wall_s_without_pauses"] = round(
            result["total_wall_s"] - result["paused_s"], 1
        )
        # Baseline 1: a surrogate on free heuristic labels, no LLM call (seed + 1: other states).
        free = free_labels.heuristic_model(
            work / "free-labels.skops", args.free_labels, args.seed + 1, args.model
        )
        observations = frame["observation"].tolist()
        result["baseline_free_labels"] = {
            "labels": args.free_labels,
            "agreement": score.model_agreement(free, observations, truth),
        }
        # The teacher against the heuristic on the run's own states (issue 15 asks ≥ 10% apart).
        heuristic = score.agreement(score.heuristic_actions(observations), truth)
        result["heuristic_on_the_same_states"] = {
            "agreement": heuristic,
            "teacher_disagrees": 1.0 - heuristic,
        }
        result["baseline_first_model_offline"] = {
            "model": first.name,
            "agreement": score.model_agreement(first, observations, truth),
        }
        if not args.no_replay:
            # The scores so far, saved before the replay (as long as the training, again): a
            # stop during it loses none of them, and the summary has them meanwhile.
            report(result)
            save_result("async_teacher", {**result, "replay": "not finished"}, args.json)
            with phases.replay_fake(args) as quicker:
                replayed = phases.replay(run, quicker, frame, first, args, bootstrap_calls)
            served = replayed["action"].astype(int).tolist()[: len(truth)]
            result["baseline_no_distiller"] = score.breakdown(replayed.iloc[: len(truth)], truth)
            result["baseline_no_distiller"]["agreement"] = score.agreement(served, truth)
            lateness = args.workdir / "replay" / "lateness.json"
            if lateness.exists():  # how late its requests went against their recorded times
                result["baseline_no_distiller"]["lateness"] = json.loads(lateness.read_text())
    report(result)
    save_result("async_teacher", result, args.json)
    if not args.no_replay:  # done: scripts/long_runs.sh does not score it again
        write_atomically(work / "result.json", json.dumps(result, indent=2) + "\n")
    return 0


def report(r: dict[str, Any]) -> None:
    main_ = r["main"]
    print(f"\n{r['teacher']}; {main_['steps']:,} training steps, {r['llm_calls']} LLM calls")
    print(f"agreement with the teacher, as served: {main_['agreement']:.3f}")
    for source, s in main_["by_source"].items():
        print(f"  {source:<22} {s['steps']:>7} steps  agreement {s['agreement']:.3f}")
    print(f"baseline, surrogate on {r['baseline_free_labels']['labels']} free heuristic labels: "
          f"{r['baseline_free_labels']['agreement']:.3f}")  # fmt: skip
    print(f"the first model alone (offline): {r['baseline_first_model_offline']['agreement']:.3f}")
    if (h := r.get("heuristic_on_the_same_states")) is not None:
        print(f"the heuristic on the same states: {h['agreement']:.3f} (the teacher disagrees "
              f"with it on {100 * h['teacher_disagrees']:.1f}% of them)")  # fmt: skip
    if "baseline_no_distiller" in r:
        print(f"baseline, the chain without the distiller (replayed): "
              f"{r['baseline_no_distiller']['agreement']:.3f}")  # fmt: skip
        if (late := r["baseline_no_distiller"].get("lateness")) is not None:
            print(f"  replayed requests over 0.1 s late: {late['over_100ms']} of {late['steps']}"
                  f" (the latest {late['max_s']:.2f} s)")  # fmt: skip
    print(f"distiller: {r['distiller']['rounds']} rounds, {r['distiller']['swaps']} swaps")
    print(f"wall time, bootstrap, first model and training: {r['total_wall_s']:,.0f} s "
          f"({r['timing_s']})")  # fmt: skip
    if r.get("paused_s"):
        print(f"  of which paused: {r['paused_s']:,.0f} s; without the pauses "
              f"{r['total_wall_s_without_pauses']:,.0f} s")  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
