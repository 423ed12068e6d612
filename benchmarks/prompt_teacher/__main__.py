"""The prompt-reading teacher (``fakes.teacher``) against the heuristic: agreement and driving.

1. **Training states**: ``--states`` states of the LLM benchmark's own kind
   (``benchmarks.async_teacher.states.bootstrap_rows``: mixed heuristic/random driving in the
   training traffic), or the checked-in test fixture with ``--states-from``. For each, the
   heuristic's action on the observation and each teacher's on the prompt (``--variant``) built
   from it: the careful teacher's match rate with the heuristic, the assertive one's
   disagreement rate, the confusion of the disagreements (heuristic → teacher), and for the
   careful one what the prompt did not show (``benchmarks.prompt_teacher.diagnose``).
2. **Driving**: ``--episodes`` seeded episodes of each ``--settings`` setting (``dilu``: DiLu's
   highway-v0, density 2, 30 s; ``train``: the training setting; ``roundabout``) per driver:
   the heuristic in-process, and each teacher through a real oracle (``python -m
   oracle_service``, chain ``claude``) whose Claude link talks to the fake Claude serving that
   teacher (``--via direct``: the teacher called in-process on the same prompt). Success and
   collision rate, mean speed, lane changes per minute; and on every state each driver visits,
   the careful teacher's match with the heuristic and the assertive one's disagreement.

Episodes are appended to ``--record`` (JSON lines, :mod:`benchmarks._record`: one episode a
line, by its setting, driver and seed) as they end and skipped when a rerun finds them there, so
a measurement longer than one sitting is run in parts (``--minutes`` stops starting episodes
after that long; a line a crash cut short is run again) and the last part reports them all::

    .venv/bin/python -m benchmarks.prompt_teacher --states 600 --episodes 25 \\
        --settings dilu,train --record runs/prompt_teacher.jsonl --minutes 14

Writes ``benchmarks/results/prompt_teacher.json`` (``prompt_teacher-TAG.json`` with ``--tag``; and
``--json`` when given).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from benchmarks._record import Record
from benchmarks._util import save_result
from benchmarks.prompt_teacher.diagnose import heuristic_action
from benchmarks.prompt_teacher.driving import SETTINGS, Body, Driver, Episode, Road, summarize
from benchmarks.prompt_teacher.states import read
from benchmarks.prompt_teacher.tally import PROFILES, Tally, report, tallies
from fakes import FakeAnthropic
from fakes.teacher import PromptTeacher
from oracle_service.contract.schemas import PROMPT_VARIANTS, Observation
from oracle_service.domain.prompts import build_prompt
from oracle_service.domain.scene import analyse

DRIVERS = ("heuristic", *PROFILES)


def training_states(args: argparse.Namespace) -> tuple[str, list[Body]]:
    if args.states_from is not None:
        return f"fixture {args.states_from}", read(args.states_from)
    from benchmarks.async_teacher.states import bootstrap_rows

    print(f"simulating {args.states} training states (seed {args.seed}) ...", file=sys.stderr)
    rows = bootstrap_rows(args.states, args.seed)
    bodies = [json.loads(r["observation"]) for r in rows]
    return (
        f"benchmarks.async_teacher.states.bootstrap_rows({args.states}, seed={args.seed})",
        bodies,
    )


@contextlib.contextmanager
def oracle_drivers(variant: str, sources: Counter[str]) -> Iterator[dict[str, Driver]]:
    """Teacher drivers that ask a real oracle (chain ``claude``) backed by the fake Claude."""
    from trainer.client import OracleClient
    from trainer.oracle_process import local_oracle

    with FakeAnthropic(answer=PromptTeacher("careful")) as fake, local_oracle(
        chain="claude", ANTHROPIC_API_KEY="sk-bench", ANTHROPIC_BASE_URL=fake.url
    ) as url, OracleClient(url, timeout=60.0) as client:  # fmt: skip

        def driver(profile: str) -> Driver:
            teacher = PromptTeacher(profile)

            def ask(body: Body) -> str:
                fake.answer = teacher  # one driver at a time: the fake serves its teacher
                answer = client.recommend({**body, "prompt": variant})
                sources[f"{answer['source']}{' (fallback)' if answer['fallback'] else ''}"] += 1
                return str(answer["label"])

            return ask

        yield {p: driver(p) for p in PROFILES}
        sources["fake errors"] = len(fake.errors)


def direct_drivers(variant: str) -> dict[str, Driver]:
    def driver(profile: str) -> Driver:
        teacher = PromptTeacher(profile)
        return lambda body: (
            teacher.decide(
                build_prompt(analyse(Observation.model_validate(body)), variant).user
            ).action
        )

    return {p: driver(p) for p in PROFILES}


def _visitor(seen: dict[str, Tally], heuristic: bool) -> Any:
    """Tallies every teacher on a visited state (when the heuristic drives, the action taken
    is the heuristic's)."""

    def visit(body: Body, action: str) -> None:
        said = action if heuristic else heuristic_action(body)
        for t in seen.values():
            t.add(body, said)

    return visit


def _label(name: str, via: str) -> str:
    return name if name == "heuristic" else f"{name} teacher ({via})"


#: An episode's identity in the record.
FIELDS = ("setting", "driver", "seed")


def load(path: Path | None) -> Record:
    """The episodes recorded in ``path`` (none when it is None or not there yet)."""
    return Record(path, FIELDS)


def drive_all(args: argparse.Namespace, done: Record) -> dict[str, Any]:
    """Run the episodes not in ``done`` (appending each to it, ``--record``) until
    ``--minutes``."""
    seeds = range(args.seed0, args.seed0 + args.episodes)
    todo = [
        (s, d, seed) for s in args.settings for d in args.drivers for seed in seeds
        if (s, _label(d, args.via), seed) not in done
    ]  # fmt: skip
    sources: Counter[str] = Counter()
    deadline = time.monotonic() + 60.0 * args.minutes
    with contextlib.ExitStack() as stack:
        drivers: dict[str, Driver] = {"heuristic": heuristic_action}
        if any(d != "heuristic" for _, d, _ in todo):
            if args.via == "oracle":
                drivers |= stack.enter_context(oracle_drivers(args.variant, sources))
            else:
                drivers |= direct_drivers(args.variant)
        roads: dict[str, Road] = {}
        for n, (setting, name, seed) in enumerate(todo):
            if time.monotonic() > deadline:
                print(f"--minutes {args.minutes} spent; {len(todo) - n} episodes left",
                      file=sys.stderr)  # fmt: skip
                break
            road = roads.get(setting) or roads.setdefault(setting, Road(setting))
            seen = tallies(args.variant)
            label = _label(name, args.via)
            before = Counter(sources)
            episode = road.episode(label, drivers[name], seed, _visitor(seen, name == "heuristic"))
            episode.visited = {p: t.counts() for p, t in seen.items()}
            episode.sources = dict(Counter(sources) - before)
            done.add(dataclasses.asdict(episode))
            print(f"{n + 1}/{len(todo)} {setting} {label} seed {seed}: "
                  f"{'crashed' if episode.crashed else 'ok'}", file=sys.stderr)  # fmt: skip
        for road in roads.values():
            road.close()
    return dict(sources)


def driving_report(args: argparse.Namespace, done: Record) -> list[dict[str, Any]]:
    seeds = set(range(args.seed0, args.seed0 + args.episodes))
    out = []
    for setting in args.settings:
        for name in args.drivers:
            label = _label(name, args.via)
            recorded = done.select(setting=setting, driver=label)
            mine = [Episode(**e) for e in sorted(recorded, key=lambda e: e["seed"])
                    if e["seed"] in seeds]  # fmt: skip
            if not mine:
                continue
            visited = {
                p: report((e.visited[p] for e in mine), diagnose=p == "careful") for p in PROFILES
            }
            answered = sum((Counter(e.sources) for e in mine), Counter())
            out.append(
                {"setting": setting, "driver": label, **summarize(mine),
                 "oracle_answers": dict(answered), "visited": visited}
            )  # fmt: skip
    return out


def headline(result: dict[str, Any]) -> str:
    states = result["training_states"]
    lines = [
        f"training states ({states['source']}): careful matches the heuristic on "
        f"{states['careful']['match_rate']:.1%}, assertive disagrees on "
        f"{states['assertive']['disagreement_rate']:.1%} of {states['careful']['states']}"
    ]
    for d in result.get("driving", []):
        lines.append(
            f"{d['setting']:10s} {d['driver']:26s} {d['episodes']:3d} episodes: success "
            f"{d['success_rate']:.0%}, {d['mean_speed']:.1f} m/s, "
            f"{d['lane_changes_per_min']:.2f} lane changes/min; on its states careful matches "
            f"{d['visited']['careful']['match_rate']:.1%}, assertive disagrees "
            f"{d['visited']['assertive']['disagreement_rate']:.1%}"
        )
    return "\n".join(lines)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=600, help="training states to simulate")
    parser.add_argument("--seed", type=int, default=0, help="of the training states")
    parser.add_argument("--states-from", type=Path, default=None, help="a states fixture instead")
    parser.add_argument("--variant", choices=PROMPT_VARIANTS, default="full")
    parser.add_argument("--episodes", type=int, default=25, help="per setting and driver; 0: none")
    parser.add_argument("--seed0", type=int, default=0, help="episode k uses seed seed0 + k")
    parser.add_argument("--settings", default="dilu,train", help=f"of {', '.join(SETTINGS)}")
    parser.add_argument("--drivers", default=",".join(DRIVERS), help=f"of {', '.join(DRIVERS)}")
    parser.add_argument("--via", choices=("oracle", "direct"), default="oracle")
    parser.add_argument("--record", type=Path, default=None, help="JSON lines of the episodes")
    parser.add_argument("--minutes", type=float, default=1e9, help="start no episode after")
    parser.add_argument("--json", type=Path, default=None, help="also write the report here")
    parser.add_argument("--tag", default="", help="save as prompt_teacher-TAG.json")
    args = parser.parse_args(argv)
    args.settings = [s.strip() for s in args.settings.split(",") if s.strip()]
    args.drivers = [d.strip() for d in args.drivers.split(",") if d.strip()]
    for what, given, known in (("driver", args.drivers, DRIVERS), ("setting", args.settings,
                                                                   SETTINGS)):  # fmt: skip
        unknown = [g for g in given if g not in known]
        if unknown:
            parser.error(f"unknown {what} {unknown}; choose from {', '.join(known)}")
    if args.states < 1 or args.episodes < 0:
        parser.error("--states must be at least 1 and --episodes at least 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    source, bodies = training_states(args)
    states = tallies(args.variant)
    for body in bodies:
        said = heuristic_action(body)
        for t in states.values():
            t.add(body, said)
    result: dict[str, Any] = {
        "variant": args.variant,
        "training_states": {
            "source": source,
            **{p: report([t.counts()], diagnose=p == "careful") for p, t in states.items()},
        },
    }
    if args.episodes:
        done = load(args.record)
        sources = drive_all(args, done)
        result |= {"episodes": args.episodes, "seed0": args.seed0, "via": args.via}
        result["fake_errors"] = sources.get("fake errors", 0)  # this invocation's
        result["driving"] = driving_report(args, done)
    print(json.dumps(result, indent=2))
    print(headline(result))
    save_result(f"prompt_teacher-{args.tag}" if args.tag else "prompt_teacher", result, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
