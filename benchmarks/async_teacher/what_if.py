"""What would meet the agreement target: bench-calls's asynchronous teacher simulated offline on
the states its training visited, under other budgets, paces and fits.

bench-calls measures one setting. Its teacher is a pure function of the prompt, so its answer
at every recorded step is known, and the loop around it (which prompts the queue asks, when the
distiller refits, what the chain serves at each step) can be run again without the oracle, the
trainer or the latency, in minutes. The states stay those of the recorded run: a policy trained
on other answers would visit slightly other ones. The loop, per scenario (:data:`SCENARIOS`):

* **start**: the run's own bootstrap (``bootstrap/bootstrap.parquet``: the teacher's labels of
  mixed driving), with ``warm`` free heuristic labels as a warm-start dataset if asked; a first
  round fits a model on them (its newest fifth held out and scored against the majority floor);
* **queue**: every step is offered with the serving model's margin (the chain's async mode at
  threshold 1.0, as bench-calls runs it): one entry per prompt, the :data:`QUEUE` most uncertain
  kept (``ORACLE_ASYNC_QUEUE_SIZE``'s default) in the oracle's own order
  (:class:`oracle_service.teacher.order.Backlog`, the uncertainty ``1 - margin`` as the chain
  offers it), a prompt asked once;
* **pace**: every ``tranche`` steps the budget grows by a fixed share of the calls after the
  bootstrap, spread over the first ``pace`` of the run (1.0: all of it; the formula of
  bench-calls's and the study's pacer, :func:`trainer.study.asynchronous.tranche_limit`);
  then the most uncertain waiting prompts are asked up to it, at once (the 1.5 s of a call is
  a few steps), and their answers cached: a later step of one of them is served it;
* **rounds**: once ``every`` new labels are in, or (``when_spent``, the distiller's default since
  2026-12-24) at least a fifth of that many when the tranche's budget is spent (and no swap is
  still on its way), the distiller's round: the newest fifth held out, the candidate fitted on
  the rest (the distiller's ``surrogate.fit``, refitted on every row or not as the scenario
  says) and swapped in, ``swap_lag`` steps later, when it is not worse than the serving model
  on that holdout;
* **served**: the cached answer, else the serving model's top class; the figure is the share of
  steps whose served answer is the teacher's, as bench-calls scores it.

Scenario ``as run`` is bench-calls's own setting: its figure beside the measured one says how
far the simulation can be trusted. The command (after bench-calls's training)::

    .venv/bin/python -m benchmarks.async_teacher.what_if [--workdir runs/bench/async_teacher]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._util import publish
from benchmarks.async_teacher.scored_steps import Steps, features_of, load_steps, prompt_key
from benchmarks.async_teacher.sim_models import Fitter, label_frame, predict
from oracle_service.teacher.order import Backlog
from trainer.study.asynchronous import tranche_limit

QUEUE = 10_000  # the oracle's default ORACLE_ASYNC_QUEUE_SIZE
HOLDOUT_SHARE = 0.2  # of a round's new labels, as the distiller's default


@dataclass(frozen=True)
class Scenario:
    name: str
    calls: int = 1000  # the whole budget, the bootstrap's calls included
    refit: bool = True  # surrogate.fit's --refit (the served model on every row)
    pace: float = 1.0  # the share of the run the calls after the bootstrap are spread over
    warm: int = 0  # free heuristic labels as the distiller's --data
    every: int = 100  # new labels per round
    tranche: int = 1000  # [steps] between two raises of the budget
    swap_lag: int = 200  # [steps] from a round's labels to its model serving (the fit, the PUT)
    #: the swap's model is the candidate fitted again with its holdout (the holdout only decides)
    with_holdout: bool = False
    #: a round on at least every // 5 new labels when the budget is spent (--round-when-spent)
    when_spent: bool = True
    #: the distiller before commit 342308f: the bootstrap was its --data as well as in the log,
    #: and the two spellings of one request did not match, so every fit had the bootstrap twice
    #: and the first round held out rows that the dataset still held (the 2026-12-17 run's)
    as_ran: bool = False


SCENARIOS: tuple[Scenario, ...] = (
    Scenario("as run"),
    Scenario("as run without the distiller", every=10**9),
    Scenario("as run with a round only every 100 labels", when_spent=False),
    Scenario("the distiller before 342308f", refit=False, as_ran=True, when_spent=False),
    Scenario("no refit (the scored fit served)", refit=False),
    Scenario("the swap fitted with its holdout", with_holdout=True),
    Scenario("the calls in the first tenth", pace=0.1),
    Scenario("the calls in the first quarter", pace=0.25),
    Scenario("the calls in the first half", pace=0.5),
    Scenario("the calls in the first quarter after a warm start", pace=0.25, warm=3000),
    Scenario("warm start on 3000 free heuristic labels", warm=3000),
    Scenario("2000 calls", calls=2000),
    Scenario("3000 calls", calls=3000),
    Scenario("3000 calls in the first quarter", calls=3000, pace=0.25),
    Scenario("5000 calls", calls=5000),
)


def simulate(
    steps: Steps,
    bootstrap: Any,
    scenario: Scenario,
    fitter: Any,
    timesteps: int | None = None,
    warm: Any = None,
    bootstrap_calls: int | None = None,
) -> dict[str, Any]:
    """One scenario over the recorded ``steps`` (``bootstrap``: the teacher's first labels, a
    dataset frame, which took ``bootstrap_calls`` of the budget, by default one a row;
    ``warm``: the warm-start dataset, used when the scenario asks). ``fitter`` fits a model on
    dataset rows (see :class:`Fitter`)."""
    from surrogate.distiller import spent_minimum
    from surrogate.refit import merge

    n = len(steps.keys)
    timesteps = timesteps or n
    boot_obs = bootstrap["observation"].tolist()
    boot_actions = bootstrap["action"].astype(int).tolist()
    labels: list[tuple[str, int]] = list(zip(boot_obs, boot_actions, strict=True))
    asked: dict[str, int] = {}  # prompt -> the teacher's answer (the cache)
    for obs, action in labels:  # the bootstrap's answers are in the cache too
        asked[prompt_key(obs)] = action
    dataset = warm if scenario.warm else None
    decisions: list[dict[str, Any]] = []

    def fit_round(new: int, serving: Any) -> tuple[Any, bool]:
        """The distiller's round on every label so far: the candidate, and whether it swaps."""
        held = labels[len(labels) - max(1, round(HOLDOUT_SHARE * new)) :]
        trained = labels[: len(labels) - len(held)]
        rows = rows_of(trained)
        candidate = fitter(rows, scenario.refit)
        X_held = features_of([o for o, _ in held])
        truth = np.array([a for _, a in held])
        score = float((predict(candidate, X_held)[0] == truth).mean())
        if serving is None:
            floor = Counter(truth.tolist()).most_common(1)[0][1] / len(truth)
            before = floor
        else:
            before = float((predict(serving, X_held)[0] == truth).mean())
        swap = score >= before
        decisions.append({"labels": len(labels), "score": round(score, 3),
                          "serving": round(before, 3), "swapped": swap})  # fmt: skip
        if swap and scenario.with_holdout:
            candidate = fitter(rows_of(labels), scenario.refit)
        return candidate, swap

    def rows_of(trained: list[tuple[str, int]]) -> Any:
        import pandas as pd

        log = label_frame([o for o, _ in trained], [a for _, a in trained], "teacher")
        if scenario.as_ran:  # the bootstrap's rows twice, none of them left out
            return pd.concat([bootstrap, log], ignore_index=True)
        return merge(dataset, log)

    model, swapped = fit_round(len(labels), None)
    if not swapped:
        raise RuntimeError("the first model is worse than the best constant answer")
    start_calls = len(labels) if bootstrap_calls is None else bootstrap_calls
    waiting: Backlog[str] = Backlog(QUEUE)  # the prompts waiting, in the oracle's order
    offered_at: dict[str, int] = {}  # prompt -> the step whose request was queued (its labels)
    order_asked: list[str] = []  # the prompts asked during training, in order
    served = np.empty(n, dtype=np.int64)
    spent, since_fit = start_calls, 0
    pending: tuple[int, Any] | None = None  # (the step it serves from, the model)
    swaps_at: list[int] = []  # the steps a new model began serving at
    offered = Counter[str]()
    least_new = spent_minimum(scenario.every)  # new labels a round on a spent budget needs
    for start in range(0, n, scenario.tranche):
        limit = tranche_limit(start, start_calls, scenario.calls, timesteps, scenario.tranche,
                              scenario.pace)  # fmt: skip
        while spent < limit and (key := waiting.pop()) is not None:
            step = offered_at.pop(key)
            answer = int(steps.truth[step])
            asked[key] = answer
            order_asked.append(key)
            labels.append((steps.observations[step], answer))
            spent += 1
            since_fit += 1
        spent_round = scenario.when_spent and spent >= limit and since_fit >= least_new
        if (since_fit >= scenario.every or spent_round) and pending is None:  # one at a time
            candidate, swap = fit_round(since_fit, model)
            since_fit = 0
            if swap:
                pending = (start + scenario.swap_lag, candidate)
        end = min(start + scenario.tranche, n)
        cut = end
        if pending is not None and start <= pending[0] < end:
            cut = pending[0]
        for lo, hi in ((start, cut), (cut, end)):
            if lo >= hi:
                continue
            if pending is not None and lo == pending[0]:
                model, pending = pending[1], None
                swaps_at.append(lo)
            actions, margins = predict(model, steps.X[lo:hi])
            for i in range(lo, hi):
                key = steps.keys[i]
                cached = asked.get(key)
                if cached is not None:
                    served[i] = cached
                    offered["cache"] += 1
                    continue
                served[i] = actions[i - lo]
                if key in waiting:
                    offered["duplicate"] += 1
                    continue
                admitted, evicted = waiting.offer(key, 1.0 - float(margins[i - lo]))
                if not admitted:  # no more uncertain than the least uncertain waiting
                    offered["dropped"] += 1
                    continue
                if evicted is not None:
                    del offered_at[evicted]
                    offered["evicted"] += 1
                offered_at[key] = i
                offered["queued"] += 1
    hits = served == steps.truth
    return {
        **asdict(scenario),
        "agreement": round(float(hits.mean()), 4),
        "windows": [round(float(w.mean()), 3) for w in np.array_split(hits, 10) if len(w)],
        "calls": spent,
        "labels": len(labels),
        "rounds": len(decisions),
        "swaps": sum(d["swapped"] for d in decisions),
        "offers": dict(offered),
        "decisions": decisions,
        "served_from": swaps_at,
        "_served": served,
        "_asked": order_asked,
    }


def spent_rounds(decisions: Path) -> bool:
    """Whether the recorded run's distiller made rounds on a spent budget: its decisions name
    their trigger (a distiller from before 2026-12-24 wrote none). No decisions (a stand-in):
    the distiller's default, yes."""
    if not decisions.is_file():
        return True
    lines = [json.loads(line) for line in decisions.read_text().splitlines() if line.strip()]
    return not lines or all("trigger" in d for d in lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--workdir",
        type=Path,
        default=Path("runs/bench/async_teacher"),
        help="bench-calls's work directory (its step log and bootstrap)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the simulation's own files (default <workdir>-what-if)",
    )
    parser.add_argument("--only", default=None, help="comma list of scenario names to run")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)  # fmt: skip
    import pandas as pd

    from benchmarks.async_teacher import free_labels, record

    work: Path = args.workdir
    settings = json.loads((work / "args.json").read_text())
    frame = record.read(work / "steps")
    boot = work / "bootstrap"  # the study's layout; a run from before it has its files in work
    if not (boot / "bootstrap.parquet").is_file():
        boot = work
    if frame.empty or not (boot / "bootstrap.parquet").is_file():
        parser.error(f"{work} holds no recorded steps or no bootstrap.parquet: run bench-calls")
    timesteps = int(settings["timesteps"])
    if len(frame) < timesteps:
        print(f"note: {len(frame):,} of {timesteps:,} steps recorded so far", file=sys.stderr)
    out = args.out or work.with_name(work.name + "-what-if")
    chosen = SCENARIOS
    if args.only:
        names = [n.strip() for n in args.only.split(",")]
        unknown = [n for n in names if n not in {s.name for s in SCENARIOS}]
        if unknown:
            parser.error(f"unknown scenario(s) {unknown}; known: {[s.name for s in SCENARIOS]}")
        chosen = tuple(s for s in SCENARIOS if s.name in names)
    # "as run" simulates the run's own pace, and its distiller: one from before 2026-12-24 wrote
    # no trigger in its decisions and made a round only every --every labels.
    pace = float(settings.get("pace", 1.0))
    when_spent = spent_rounds(work / "distiller" / "decisions.jsonl")
    chosen = tuple(
        replace(s, pace=pace, when_spent=s.when_spent and when_spent)
        if s.name.startswith("as run")
        else s
        for s in chosen
    )
    print(f"scoring {len(frame):,} recorded steps against the teacher ...", file=sys.stderr)
    profile = settings["profile"]
    steps = load_steps(frame["observation"].tolist(), profile, out / f"steps-{profile}.npz")
    bootstrap = pd.read_parquet(boot / "bootstrap.parquet")
    marker = boot / "bootstrap.json"  # the ledger's calls after the bootstrap, as the pacer's
    bootstrap_calls = json.loads(marker.read_text())["calls"] if marker.is_file() else None
    warm = None
    if any(s.warm for s in chosen):
        # bench-calls's free labels (baseline 1: seed + 1) where they are as many, else new ones
        labels = max(s.warm for s in chosen)
        held = work / "free-labels.parquet"  # read only: a count that differs makes new ones
        data = held if free_labels.has_labels(held, labels) else out / "free-labels.parquet"
        seed = int(settings["seed"]) + 1  # baseline 1's
        warm = pd.read_parquet(free_labels.heuristic_labels(data, labels, seed))
    measured = frame["action"].astype(int).to_numpy() == steps.truth
    proxy = bool(settings.get("proxy"))  # benchmarks.async_teacher.proxy's stand-in states
    result: dict[str, Any] = {
        "workdir": str(work),
        "states": settings.get("states", "bench-calls's recorded run"),
        "steps": len(frame),
        "timesteps": timesteps,
        # what the run was served (a stand-in's were the teacher's own: nothing to measure)
        "measured_agreement": None if proxy else round(float(measured.mean()), 4),
        "heuristic_agreement": round(float((steps.heuristic == steps.truth).mean()), 4),
        "scenarios": [],
    }
    for scenario in chosen:
        print(f"scenario {scenario.name!r} ...", file=sys.stderr)
        fitter = Fitter(out / "fits", int(settings["seed"]), settings["model"])
        sim = simulate(steps, bootstrap, scenario, fitter, timesteps, warm, bootstrap_calls)
        sim.pop("_served"), sim.pop("_asked")
        result["scenarios"].append(sim)
        print(f"  agreement {sim['agreement']:.3f} ({sim['calls']} calls, {sim['swaps']} of "
              f"{sim['rounds']} rounds swapped)", file=sys.stderr)  # fmt: skip
    name = "async_teacher_what_if_proxy" if proxy else "async_teacher_what_if"
    publish(name, result, headline(result), args.json)
    return 0


def headline(r: dict[str, Any]) -> str:
    measured = r["measured_agreement"]
    lines = [
        f"agreement over {r['steps']:,} recorded steps ({r.get('states', 'bench-calls')}): "
        + (f"measured {measured:.3f}; " if measured is not None else "")
        + f"the heuristic alone {r['heuristic_agreement']:.3f}"
    ]
    lines += [f"  {s['name']:<50} {s['agreement']:.3f}  ({s['calls']} calls)"
              for s in r["scenarios"]]  # fmt: skip
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
