"""bench-calls (``benchmarks.async_teacher``) decides as it did before it used the study's
bootstrap, first model and pacer and the queue's own order (issue 28, item 3).

``tests/data/async_teacher_decisions.json`` was written by the code of commit abe5277, before
that change (the benchmark's own bootstrap, first model and ``Pacer`` in
``benchmarks/async_teacher/phases.py``, and ``what_if``'s two heaps), on short seeded runs:

* ``what_if``: three scenarios simulated on the 440 recorded steps of ``test_bench_what_if``'s
  fixture (a round on a spent budget; the calls in the first quarter; a queue of 15 that evicts
  and drops): every round's decision, the steps a model began serving at, the offers' fate, the
  prompts asked in order and the answer served at each step;
* ``pacer``: the budget limit at steps over six runs (with and without a pace);
* ``bootstrap``: a real oracle on the fake Claude (the assertive prompt teacher, no latency):
  the 40 bootstrap states (a digest of each observation, its prompt variant left out: the study's
  bootstrap names it, the old one left it to the default), the teacher's labels, the ledger's
  calls after them, and the distiller's first round. The round's holdout is the newest fifth of
  the distillation log, in the order the teacher's answers arrived (the label job asks 8 at a
  time), so which 8 labels it holds varies from run to run, on the old code as well (its
  candidate scored 0.75 and 0.875 in two runs): of the round, what does not depend on that order
  is compared (the labels, the holdout's size, the training rows, the decision).

The benchmark's training itself runs on the wall clock (the teacher's latency against the
trainer's speed), so it is not compared step by step; what decides it is here."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks.async_teacher import what_if
from benchmarks.async_teacher.what_if import Fitter, Scenario, load_steps, simulate
from tests.surrogate.conftest import random_observation, synthetic_frame
from trainer.study.asynchronous import AsyncSpec, tranche_limit

RECORDED = json.loads((Path(__file__).parent / "data" / "async_teacher_decisions.json").read_text())

SCENARIOS = {  # name -> (scenario, queue size: None for what_if's own)
    "spent rounds": (Scenario("spent rounds", calls=110, every=10, tranche=50, swap_lag=10), None),
    "early pace": (
        Scenario("early pace", calls=110, every=25, tranche=50, pace=0.25, swap_lag=10),
        None,
    ),
    "a queue of 15": (
        Scenario("a queue of 15", calls=160, every=20, tranche=40, swap_lag=10, when_spent=False),
        15,
    ),
}


@pytest.fixture(scope="module")
def recorded_steps():
    """``test_bench_what_if``'s recorded run: 400 states, 40 of them met again."""
    rng = np.random.default_rng(21)
    bodies = [json.dumps(random_observation(rng)) for _ in range(400)]
    bodies += bodies[:40]
    steps = load_steps(bodies, "assertive")
    bootstrap = synthetic_frame(rows=60, seed=22)
    bootstrap["action"] = load_steps(bootstrap["observation"].tolist(), "assertive").truth
    return steps, bootstrap


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_what_if_decides_as_before(name, recorded_steps, tmp_path, monkeypatch):
    steps, bootstrap = recorded_steps
    scenario, queue = SCENARIOS[name]
    if queue is not None:
        monkeypatch.setattr(what_if, "QUEUE", queue)
    sim = simulate(steps, bootstrap, scenario, Fitter(tmp_path), timesteps=400)
    got = {
        "agreement": sim["agreement"], "calls": sim["calls"], "labels": sim["labels"],
        "rounds": sim["rounds"], "swaps": sim["swaps"],
        "offers": dict(sorted(sim["offers"].items())), "decisions": sim["decisions"],
        "served_from": sim["served_from"], "asked": sim["_asked"],
        "served": [int(a) for a in sim["_served"]],
    }  # fmt: skip
    assert got == RECORDED["what_if"][name]


def test_the_recorded_queue_evicted_and_dropped():
    """The small queue's scenario exercises the order's every branch."""
    offers = RECORDED["what_if"]["a queue of 15"]["offers"]
    assert offers["evicted"] > 0 and offers["dropped"] > 0 and offers["queued"] > 0


def test_the_pace_is_as_before():
    for run in RECORDED["pacer"]:
        spec = AsyncSpec(bootstrap=1, calls=run["total"], tranche_every=run["every"])
        for step, limit in run["limits"]:
            args = (step, run["start"], run["total"], run["timesteps"], run["every"], run["pace"])
            assert tranche_limit(*args) == limit, run
            assert spec.tranche_limit(step, run["start"], run["timesteps"], run["pace"]) == limit
    with pytest.raises(ValueError, match=r"pace must be in \(0, 1\], got 0"):
        tranche_limit(0, 300, 1000, 100_000, 1000, pace=0.0)


def _digest(text: str) -> str:
    body = json.loads(text)
    body.pop("prompt", None)
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


@pytest.mark.slow
def test_the_bootstrap_and_the_first_model_are_as_before(tmp_path):
    """The study's bootstrap on the benchmark's states, through a real oracle on the fake
    Claude, then the study's first model: the same states, labels, calls and first round."""
    import pandas as pd

    from benchmarks.async_teacher import __main__ as command
    from benchmarks.async_teacher import phases
    from fakes import FakeAnthropic
    from fakes.teacher import PromptTeacher

    work = tmp_path / "work"
    args = command.parse(["--bootstrap", "40", "--calls", "100", "--latency", "0",
                          "--timesteps", "4000", "--workdir", str(work)])  # fmt: skip
    run = phases.job(args)
    fake = FakeAnthropic(answer=PromptTeacher(args.profile), latency=args.latency, seed=args.seed)
    with fake, phases.oracle(run.cache, fake, args) as url:
        calls = phases.bootstrap(run, url)
        first = phases.first_model(run, url)
        assert phases.bootstrap(run, url) == calls  # done: not redone
    frame = pd.read_parquet(run.boot / "bootstrap.parquet")
    decision = json.loads((run.distiller / "decisions.jsonl").read_text().splitlines()[0])
    keep = ("labels", "new", "holdout", "train_rows", "serving_score", "decision")
    expected = RECORDED["bootstrap"]
    assert (
        calls == expected["calls"] == json.loads((run.boot / "bootstrap.json").read_text())["calls"]
    )
    assert [_digest(o) for o in frame["observation"]] == expected["states"]
    assert frame["action"].astype(int).tolist() == expected["actions"]
    assert {k: decision.get(k) for k in keep} == {k: expected["first_round"][k] for k in keep}
    assert first.is_file() and first.parent == run.distiller / "models"
