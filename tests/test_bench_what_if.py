"""``benchmarks.async_teacher.what_if``: the asynchronous teacher's loop simulated offline, on
a few hundred recorded steps with the real fit (``surrogate.fit`` as the distiller runs it)."""

from __future__ import annotations

import json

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
    scenario = Scenario("test", calls=110, every=10, tranche=50, swap_lag=10)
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


def test_a_pace_spends_the_calls_early_and_more_calls_buy_more_labels(recorded, tmp_path):
    steps, bootstrap = recorded
    scenario = Scenario("early", calls=110, every=25, tranche=50, pace=0.25, swap_lag=10)
    early = simulate(steps, bootstrap, scenario, Fitter(tmp_path), timesteps=400)
    # All 50 calls after the bootstrap are asked in the first quarter's two tranches (the
    # first raise finds the queue empty: nothing was offered yet).
    assert early["calls"] == 110
    first_quarter = {steps.keys[i] for i in range(100)}
    assert set(early["_asked"]) <= first_quarter
    scenario = Scenario("more", calls=160, every=25, tranche=50, swap_lag=10)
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
