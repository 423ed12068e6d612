"""``benchmarks.async_teacher.what_if``: the asynchronous teacher's loop simulated offline, on
a few hundred recorded steps with the real fit (``surrogate.fit`` as the distiller runs it)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from benchmarks.async_teacher import score
from benchmarks.async_teacher.score import prompt_teacher, teacher_actions
from benchmarks.async_teacher.what_if import Fitter, Scenario, load_steps, prompt_key, simulate
from tests.surrogate.conftest import random_observation, synthetic_frame


@pytest.fixture(scope="module")
def recorded():
    rng = np.random.default_rng(21)
    bodies = [json.dumps(random_observation(rng)) for _ in range(400)]
    bodies += bodies[:40]  # the run meets some states again
    steps = load_steps(bodies, "assertive")
    bootstrap = synthetic_frame(rows=60, seed=22)
    bootstrap["action"] = load_steps(bootstrap["observation"].tolist(), "assertive").truth
    return steps, bootstrap


def test_the_budget_is_spent_on_new_prompts_once_each_and_rounds_refit(recorded, tmp_path):
    steps, bootstrap = recorded
    scenario = Scenario("test", calls=110, every=10, tranche=50, swap_lag=10, when_spent=False)
    sim = simulate(steps, bootstrap, scenario, Fitter(tmp_path), timesteps=400)
    # Every call of the budget was spent (the queue always had prompts), no prompt twice.
    assert sim["calls"] == 110 and len(sim["_asked"]) == 110 - 60
    assert len(set(sim["_asked"])) == len(sim["_asked"])
    assert sim["labels"] == 110
    # After the first model's, a round once 10 new labels are in (a tranche brings 6 or 7).
    grown = np.diff([d["labels"] for d in sim["decisions"]])
    assert sim["decisions"][0]["labels"] == 60 and len(grown) >= 3 and (grown >= 10).all()
    # A swapped candidate serves from swap_lag steps after its round (the first from step 0).
    assert 1 <= len(sim["served_from"]) <= sim["swaps"] - 1
    assert all(0 < step < 400 for step in sim["served_from"])
    assert all(d["swapped"] == (d["score"] >= d["serving"]) for d in sim["decisions"])
    # A prompt met again after it was asked is served the teacher's answer (the cache).
    served = sim["_served"]
    asked = set(sim["_asked"])
    again = [i for i in range(400, 440) if steps.keys[i] in asked]
    assert again and all(served[i] == steps.truth[i] for i in again)
    assert sim["offers"]["cache"] >= len(again)
    # The figure is the share of steps served the teacher's answer.
    assert sim["agreement"] == round(float((served == steps.truth).mean()), 4)
    assert len(sim["windows"]) == 10
    # With a round on a spent budget (the distiller's default), each tranche's 6 or 7 labels
    # (at least 10 // 5 = 2) make a round once its budget is spent.
    spent = simulate(steps, bootstrap, replace(scenario, when_spent=True), Fitter(tmp_path),
                     timesteps=400)  # fmt: skip
    grown = np.diff([d["labels"] for d in spent["decisions"]])
    assert spent["calls"] == 110 and spent["rounds"] > sim["rounds"]
    assert (grown >= 2).all() and (grown < 10).any()


def test_a_pace_spends_the_calls_early_and_more_calls_buy_more_labels(recorded, tmp_path):
    steps, bootstrap = recorded
    scenario = Scenario("early", calls=110, every=25, tranche=50, pace=0.25, swap_lag=10)
    early = simulate(steps, bootstrap, scenario, Fitter(tmp_path), timesteps=400)
    # All 50 calls after the bootstrap are asked in the first quarter's two tranches (the
    # first raise finds the queue empty: nothing was offered yet).
    assert early["calls"] == 110
    first_quarter = {steps.keys[i] for i in range(100)}
    assert set(early["_asked"]) <= first_quarter
    scenario = Scenario("more", calls=160, every=25, tranche=50, swap_lag=10, when_spent=False)
    more = simulate(steps, bootstrap, scenario, Fitter(tmp_path), timesteps=400)
    assert more["calls"] == 160 and more["rounds"] == 1 + 100 // 25


def test_the_scored_steps_are_the_teachers_answers_and_are_kept_for_the_next_start(
    recorded, tmp_path, monkeypatch
):
    steps, _ = recorded
    bodies = steps.observations[:50]
    assert steps.truth[:50].tolist() == teacher_actions(bodies, prompt_teacher("assertive"))
    assert steps.keys[400:440] == steps.keys[:40]  # one prompt, one key
    assert steps.keys[0] == prompt_key(bodies[0]) and len(set(steps.keys[:400])) > 390
    cache = tmp_path / "steps.npz"
    first = load_steps(bodies, "assertive", cache)
    with monkeypatch.context() as m:
        m.setattr(score, "prompt_teacher", lambda profile: pytest.fail("scored again"))
        again = load_steps(bodies, "assertive", cache)  # read back, not scored again
    assert cache.is_file() and again.keys == first.keys
    np.testing.assert_array_equal(again.X, first.X)
    np.testing.assert_array_equal(again.truth, first.truth)
    # Other steps of the same number, or another teacher: scored, not read back.
    others = steps.observations[50:100]
    assert load_steps(others, "assertive", cache).keys == steps.keys[50:100]
    careful = load_steps(others, "careful", cache)
    assert careful.truth.tolist() == teacher_actions(others, prompt_teacher("careful"))


def _workdir(tmp_path, recorded, free_rows):
    """A bench-calls work directory as what_if reads it: its settings, its step log (the answer
    served at each step), its bootstrap, and its free heuristic labels of ``free_rows`` rows."""
    from benchmarks.async_teacher import record

    steps, bootstrap = recorded
    work = tmp_path / "async_teacher"
    log = record.StepLog(work / "steps", flush_every=150)
    for i, body in enumerate(steps.observations[:400]):
        served = steps.truth[i] if i % 4 else steps.heuristic[i]  # 3 in 4 steps the teacher's
        log.add(json.loads(body), {"action": int(served), "source": "surrogate", "deferred": True})
    log.close()
    (work / "bootstrap").mkdir()
    bootstrap.to_parquet(work / "bootstrap" / "bootstrap.parquet", index=False)
    synthetic_frame(rows=free_rows, seed=23).to_parquet(work / "free-labels.parquet", index=False)
    settings = {"timesteps": 400, "profile": "assertive", "seed": 0, "model": "xgb"}
    (work / "args.json").write_text(json.dumps(settings))
    return work


def test_main_scores_the_recorded_run_and_warm_starts_on_bench_calls_free_labels(
    recorded, tmp_path, monkeypatch
):
    import benchmarks._util
    import benchmarks.async_teacher.states
    from benchmarks.async_teacher import what_if

    steps, _ = recorded
    work = _workdir(tmp_path, recorded, free_rows=3000)
    monkeypatch.setattr(benchmarks._util, "RESULTS", tmp_path / "results")
    # bench-calls's 3,000 free labels are the warm start's: none are made again.
    monkeypatch.setattr(benchmarks.async_teacher.states, "bootstrap_rows",
                        lambda *a: pytest.fail("free labels made again"))  # fmt: skip
    settings = json.loads((work / "args.json").read_text())
    (work / "args.json").write_text(json.dumps({**settings, "pace": "0.5"}))  # as bench-calls's
    chosen = "as run,warm start on 3000 free heuristic labels"
    assert what_if.main(["--workdir", str(work), "--only", chosen]) == 0
    result = json.loads((tmp_path / "results" / "async_teacher_what_if.json").read_text())
    served = np.where(np.arange(400) % 4, steps.truth[:400], steps.heuristic[:400])
    assert result["steps"] == 400 and result["timesteps"] == 400
    assert result["measured_agreement"] == round(float((served == steps.truth[:400]).mean()), 4)
    heuristic = float((steps.heuristic[:400] == steps.truth[:400]).mean())
    assert result["heuristic_agreement"] == round(heuristic, 4)
    assert [s["name"] for s in result["scenarios"]] == chosen.split(",")
    assert [s["warm"] for s in result["scenarios"]] == [0, 3000]
    assert [s["pace"] for s in result["scenarios"]] == [0.5, 1.0]  # "as run" is the run's pace
    assert all(0.0 <= s["agreement"] <= 1.0 and s["rounds"] >= 1 for s in result["scenarios"])
    assert (work.with_name("async_teacher-what-if") / "steps-assertive.npz").is_file()
    # A work directory of bench-calls from before the study's layout: its bootstrap at the top.
    (work / "bootstrap" / "bootstrap.parquet").rename(work / "bootstrap.parquet")
    (work / "bootstrap").rmdir()
    assert what_if.main(["--workdir", str(work), "--only", "as run"]) == 0
    again = json.loads((tmp_path / "results" / "async_teacher_what_if.json").read_text())
    assert again["scenarios"][0] == result["scenarios"][0]


def test_main_refuses_an_unknown_scenario_and_a_run_with_no_recorded_steps(
    recorded, tmp_path, capsys
):
    from benchmarks.async_teacher import what_if

    work = _workdir(tmp_path, recorded, free_rows=20)
    with pytest.raises(SystemExit) as exc:
        what_if.main(["--workdir", str(work), "--only", "as run,10000 calls"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unknown scenario(s) ['10000 calls']" in err and "'3000 calls'" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "args.json").write_text((work / "args.json").read_text())
    with pytest.raises(SystemExit):
        what_if.main(["--workdir", str(empty)])
    assert "holds no recorded steps or no bootstrap.parquet: run bench-calls" in (
        capsys.readouterr().err
    )


def test_a_stand_in_from_a_distillation_log_is_simulated_and_published_as_one(
    recorded, tmp_path, monkeypatch, capsys
):
    """``benchmarks.async_teacher.proxy`` makes a what_if work directory of another training's
    distillation log: its steps in order, the teacher's answers; what_if publishes its figures
    under their own name, with no "measured" figure, and the summary says whose states."""
    import benchmarks._util
    from benchmarks.async_teacher import proxy, record, what_if
    from benchmarks.summary_scale import FIGURES

    steps, bootstrap = recorded
    log = tmp_path / "llm-answers.jsonl"
    with log.open("w") as f:
        for body, action in zip(steps.observations[:300], steps.truth[:300], strict=True):
            f.write(json.dumps({"ts": 0.0, "observation": json.loads(body), "action": int(action),
                                "label": "x"}) + "\n")  # fmt: skip
    boot = tmp_path / "bootstrap.parquet"
    bootstrap.to_parquet(boot, index=False)
    work = tmp_path / "proxy"
    assert proxy.main(["--log", str(log), "--bootstrap", str(boot), "--out", str(work),
                       "--steps", "250"]) == 0  # fmt: skip
    frame = record.read(work / "steps")
    assert frame["step"].tolist() == list(range(250))
    assert frame["observation"].map(json.loads).tolist() == [
        json.loads(b) for b in steps.observations[:250]
    ]
    assert frame["action"].tolist() == steps.truth[:250].tolist()
    monkeypatch.setattr(benchmarks._util, "RESULTS", tmp_path / "results")
    assert what_if.main(["--workdir", str(work), "--only", "as run"]) == 0
    result = json.loads((tmp_path / "results" / "async_teacher_what_if_proxy.json").read_text())
    assert not (tmp_path / "results" / "async_teacher_what_if.json").exists()
    assert result["measured_agreement"] is None and result["steps"] == 250
    assert result["states"].startswith("a stand-in: the first 250 states of")
    (row,) = FIGURES["async_teacher_what_if_proxy"](result)
    assert "250 stand-in training states" in row.figure and "measured" not in row.baseline
    # A log line that is not one is named, and the work directory made before stays whole.
    log.write_text('{"observation": {}}\n')
    with pytest.raises(SystemExit):
        proxy.main(["--log", str(log), "--bootstrap", str(boot), "--out", str(work)])
    assert f"{log}:1 is not a distillation log line" in capsys.readouterr().err
    assert record.read(work / "steps")["step"].tolist() == list(range(250))
    assert not (tmp_path / "proxy.partial").exists()


def test_every_scenario_can_be_named_in_only():
    """``--only`` takes a comma list: no scenario's name holds a comma, and none is twice."""
    from benchmarks.async_teacher.what_if import SCENARIOS

    names = [s.name for s in SCENARIOS]
    assert all("," not in n for n in names) and len(set(names)) == len(names)


def test_as_run_simulates_the_recorded_distillers_rounds(tmp_path):
    """A distiller from before the round on a spent budget wrote no trigger: "as run" then
    simulates rounds every --every labels only."""
    from benchmarks.async_teacher.what_if import spent_rounds

    decisions = tmp_path / "decisions.jsonl"
    assert spent_rounds(decisions) is True  # none recorded (a stand-in): the default
    decisions.write_text('{"round": 1, "decision": "swapped"}\n')
    assert spent_rounds(decisions) is False
    decisions.write_text('{"round": 1, "trigger": "every"}\n{"round": 2, "trigger": "spent"}\n')
    assert spent_rounds(decisions) is True
