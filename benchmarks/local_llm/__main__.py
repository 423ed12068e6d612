"""The local model as a teacher (issue 30), beside the heuristic and the prompt-reading fakes.

SmolLM2-135M (``make llm-server``) is a weak driver that reads the prompt; this measures how
weak, on the same states and episodes as the heuristic and ``fakes.teacher``'s ``careful`` and
``assertive`` teachers (each behind a fake OpenAI-compatible server in this process, one that
takes what llama-cpp-python's server takes):

1. **Answers** (:mod:`.answers`): on each state set (:mod:`.states`: ``fixture``, the scene test
   set; ``training``, the LLM benchmark's training states), each teacher through the oracle's
   own ``openai`` link in each ``--modes`` (``off``: free text; ``json_object``: constrained to
   the five action names): latency per call (p50, p99), the share of answers parsed (and how),
   agreement with the heuristic, the answer distribution. A free answer may run to
   ``--max-tokens``: ``--free-states`` caps the states asked free per set.
2. **Driving** (:mod:`.driving`): each driver as ``trainer.evaluate``'s ``llm`` policy through a
   real oracle, ``--episodes`` seeded episodes per setting (``train``: the training setting;
   ``dilu``: DiLu's), in ``--drive-mode``: success, mean speed, lane changes per minute, with
   95% bootstrap intervals (:mod:`.figures`), and the share of answers the heuristic gave in
   the model's place (a failed call's fallback).

Everything measured is appended to ``--workdir``'s record files as it comes (``answers.jsonl``,
``driving.jsonl``) and skipped by a rerun, so a measurement longer than one sitting is run in
parts (``--minutes`` stops starting new work after that long); the last part reports it all::

    .venv/bin/python -m benchmarks.local_llm --minutes 50    # starts the local model itself

(``make bench-local-llm``; ``--llm-url http://127.0.0.1:8080/v1`` asks one already running,
``make llm-server``'s, instead). The server it starts runs on 2 threads, beside this process.

Writes ``benchmarks/results/local_llm.json`` (``local_llm-TAG.json`` with ``--tag``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks._record import Record
from benchmarks._util import publish
from benchmarks.local_llm import driving
from benchmarks.local_llm.answers import (
    FIELDS,
    HEURISTIC,
    Job,
    answers,
    run_endpoint,
    run_heuristic,
)
from benchmarks.local_llm.figures import answer_figures, driving_figures, num, pct
from benchmarks.local_llm.servers import LLM_URL, LOCAL, TEACHERS, THREADS, endpoints, progress
from benchmarks.local_llm.states import SETS, state_set
from oracle_service.links.llm import LLMOptions
from oracle_service.links.structured import STRUCTURED_MODES


def jobs(args: argparse.Namespace) -> tuple[dict[str, str], list[Job]]:
    """Where each state set comes from, and every (set, teacher, mode) to answer."""
    sources, found = {}, []
    for name in args.sets:
        source, bodies = state_set(name, args.states, args.seed, args.workdir)
        if args.first is not None:
            source, bodies = f"the first {args.first} of {source}", bodies[: args.first]
        sources[name] = f"{source}: {len(bodies)} states"
        found.append(Job(name, bodies, HEURISTIC, "-"))
        found += [Job(name, bodies, t, m) for t in args.teachers for m in args.modes]
    return sources, found


def report(args: argparse.Namespace, record: Record, all_jobs: list[Job]) -> list[dict[str, Any]]:
    out = []
    for job in all_jobs:
        if job.teacher == HEURISTIC:
            continue
        base = Job(job.states, job.bodies, HEURISTIC, "-")
        heuristic = {item["index"]: item["action"] for item in answers(record, base)}
        items = list(answers(record, job))
        if items:
            wanted = len(job.bodies) if job.mode != "off" else min(args.free_states,
                                                                    len(job.bodies))  # fmt: skip
            out.append({"states": job.states, "teacher": job.teacher, "mode": job.mode,
                        "asked": wanted, **answer_figures(items, heuristic)})  # fmt: skip
    for job in (j for j in all_jobs if j.teacher == HEURISTIC):
        items = list(answers(record, job))
        if items:
            out.append({"states": job.states, "teacher": HEURISTIC, "mode": "-",
                        "asked": len(job.bodies), **answer_figures(items, {
                            i["index"]: i["action"] for i in items})})  # fmt: skip
    return out


def driving_report(args: argparse.Namespace, record: Record) -> list[dict[str, Any]]:
    seeds = range(args.seed0, args.seed0 + args.episodes)
    out = []
    for setting in args.settings:
        for driver in args.drivers:
            episodes = driving.episodes_of(record, setting, driver, seeds)
            if episodes:
                sources = driving.sources_of(record, setting, driver)
                mode = "-" if driver == HEURISTIC else args.drive_mode
                out.append({"setting": setting, "driver": driver, "mode": mode,
                            **driving_figures(episodes, sources),
                            "costs": driving.costs_of(record, setting, driver)})  # fmt: skip
    return out


def headline(result: dict[str, Any]) -> str:
    lines = []
    for a in result["answers"]:
        lat = a["latency"]
        p50 = f"{1000 * lat['p50_s']:.1f}" if lat["p50_s"] is not None else "n/a"
        p99 = f"{1000 * lat['p99_s']:.1f}" if lat["p99_s"] is not None else "n/a"
        lines.append(
            f"{a['states']:8s} {a['teacher']:9s} {a['mode']:11s} {a['answered']:4d}/"
            f"{a['asked']:<4d} p50 {p50} ms, p99 {p99} ms; parsed {pct(a['parsed'])}; "
            f"= heuristic {pct(a['agreement_with_heuristic'])}"
        )
    for d in result.get("driving", []):
        lines.append(
            f"{d['setting']:5s} {d['driver']:9s} {d['episodes']:3d} episodes: success "
            f"{pct(d['success'], 0)}, {num(d['mean_speed'], 1)} m/s, "
            f"{num(d['lane_changes_per_min'])} lane changes/min; fallback {d['fallback_share']}"
        )
    return "\n".join(lines)


def _names(text: str, known: tuple[str, ...], what: str, parser: argparse.ArgumentParser) -> list:
    names = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [n for n in names if n not in known]
    if unknown:
        parser.error(f"unknown {what} {unknown}; choose from {', '.join(known)}")
    return names


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add = parser.add_argument
    add(
        "--llm-url",
        default=None,
        help=f"a running local model's /v1 URL (make llm-server: "
        f"{LLM_URL}); default: start one here, {THREADS} threads",
    )
    add("--llm-model", default=None, help="model name to send (default: the server's first)")
    add("--teachers", default=",".join(TEACHERS), help=f"answering states, of {TEACHERS}")
    add("--modes", default="off,json_object", help="ORACLE_LLM_STRUCTURED modes to answer in")
    add("--sets", default=",".join(SETS), help=f"state sets, of {SETS}")
    add("--states", type=int, default=600, help="states of the training set")
    add("--seed", type=int, default=0, help="of the training set (the benchmark's own: 0)")
    add("--first", type=int, default=None, help="only the first N states of each set")
    add("--free-states", type=int, default=100, help="states per set asked in mode off")
    add("--max-tokens", type=int, default=300, help="ORACLE_LLM_MAX_TOKENS (the oracle's)")
    add("--timeout", type=float, default=30.0, help="[s] per request (ORACLE_LLM_TIMEOUT)")
    add("--episodes", type=int, default=25, help="per setting and driver; 0: no driving")
    add("--seed0", type=int, default=0, help="episode k uses seed seed0 + k")
    add("--settings", default="train,dilu", help=f"of {tuple(driving.SETTINGS)}")
    add("--drivers", default=f"{HEURISTIC},{','.join(TEACHERS)}", help="who drives")
    add("--drive-mode", default="json_object", choices=STRUCTURED_MODES)
    add("--chunk", type=int, default=5, help="episodes driven side by side, recorded together")
    add("--workdir", type=Path, default=Path("runs/bench/local_llm"), help="the record files")
    add("--minutes", type=float, default=1e9, help="start nothing new after this long")
    add("--json", type=Path, default=None, help="also write the report here")
    add("--tag", default="", help="save as local_llm-TAG.json")
    args = parser.parse_args(argv)
    args.teachers = _names(args.teachers, TEACHERS, "teacher", parser)
    args.modes = _names(args.modes, STRUCTURED_MODES, "mode", parser)
    args.sets = _names(args.sets, SETS, "state set", parser)
    args.settings = _names(args.settings, tuple(driving.SETTINGS), "setting", parser)
    args.drivers = _names(args.drivers, (HEURISTIC, *TEACHERS), "driver", parser)
    for name in ("states", "chunk", "max_tokens"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.first is not None and args.first < 1:
        parser.error("--first must be at least 1")
    if args.episodes < 0 or args.free_states < 0 or args.timeout <= 0:
        parser.error("--episodes and --free-states must be >= 0, --timeout > 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    deadline = time.monotonic() + 60.0 * args.minutes
    answers_record = Record(args.workdir / "answers.jsonl", FIELDS)
    drive_record = Record(args.workdir / "driving.jsonl", driving.FIELDS)
    options = LLMOptions(max_tokens=args.max_tokens, timeout=args.timeout)
    try:
        sources, all_jobs = jobs(args)
        names = {*args.teachers, *(d for d in args.drivers if d != HEURISTIC and args.episodes)}
        with endpoints(names, args.llm_url, args.llm_model, args.workdir) as servers:
            for job in all_jobs:
                if job.teacher == HEURISTIC:
                    run_heuristic(job, answers_record, progress)
                    continue
                n = len(job.bodies)
                indices = range(min(args.free_states, n) if job.mode == "off" else n)
                run_endpoint(job, servers[job.teacher], answers_record, progress,
                             options=options, indices=indices, deadline=deadline)  # fmt: skip
            seeds = range(args.seed0, args.seed0 + args.episodes)
            for driver in args.drivers if args.episodes else ():
                driving.drive(driver, args.settings, seeds, servers, drive_record, progress,
                              mode=args.drive_mode, chunk=args.chunk,
                              deadline=deadline)  # fmt: skip
            model = servers[LOCAL].model if LOCAL in servers else None
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if time.monotonic() > deadline:
        progress(f"--minutes {args.minutes:g} spent: rerun the same command to go on")
    result: dict[str, Any] = {
        "local_model": {"url": args.llm_url, "model": model},
        "options": {
            "max_tokens": args.max_tokens,
            "timeout_s": args.timeout,
            "free_states": args.free_states,
            "modes": args.modes,
        },
        "state_sets": sources,
        "answers": report(args, answers_record, all_jobs),
        "episodes": args.episodes,
        "seed0": args.seed0,
        "driving": driving_report(args, drive_record),
    }
    publish(f"local_llm-{args.tag}" if args.tag else "local_llm", result, headline(result),
            args.json)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
