"""The calls a method uses beside those its runs made (trainer.study.usage): every arm that asks
the oracle asks it at each step, but rl+dqfd reads only its demonstrations' answers, rl+jsrl
its guided decisions', rl+distill those of the steps while lambda_t > 0. In process, on run
directories written by hand (progress.json and demonstrations.npz as the trainer writes them)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from oracle_service.contract.schemas import LinkPrice
from trainer.study import collect
from trainer.study import report as report_module
from trainer.study.cost import PromptTokens, TeacherModel, counterfactual
from trainer.study.layout import Layout
from trainer.study.spec import resolve
from trainer.study.usage import AT_MOST, EXACT, used_calls

STEPS = 1000
ARMS = ["rl+llm", "rl+placebo", "rl+jsrl", "rl+dqfd", "rl+distill", "rl+shield"]


def _prices() -> collect.Pricing:
    price = LinkPrice(model="m", input=3.0, output=15.0, cache_write=3.75, cache_read=0.3)
    tokens = PromptTokens("highway", 300, 500.0, 10, "full", "test")
    return collect.Pricing(TeacherModel(), price, {("highway", "full"): tokens})


def _trained(tmp_path: Path, guided_cache: int = 0):
    """A study of the teaching arms, one finished run each: every asking arm asked at all
    1,000 steps (990 from the teacher, 10 from the cache), rl+jsrl's guide drove 120 of them,
    rl+dqfd recorded 50 demonstration steps; the placebo asked its generator."""
    study = resolve({
        "arms": ARMS,
        "env": {"highway": {"seeds": [0], "timesteps": STEPS}},
        "arm": {"rl+distill": {"train": {"teach_fraction": 0.3}}},
    })  # fmt: skip
    layout = Layout(tmp_path)
    for run in study.runs:
        folder = layout.run_dir(run)
        folder.mkdir(parents=True)
        (folder / "model.zip").write_bytes(b"")
        sources = {"heuristic": STEPS - 10, "cache": 10}
        progress = {"done": True, "timesteps": STEPS, "total": STEPS, "oracle_asked": STEPS,
                    "oracle_sources": sources}  # fmt: skip
        if run.arm == "rl+placebo":
            progress["oracle_sources"] = {"placebo": STEPS}
        if run.arm == "rl+jsrl":
            progress.update(teach_steps=STEPS, guided=120, shielded=0)
            progress["oracle_sources"] = {"heuristic": STEPS - guided_cache, "cache": guided_cache}
        (folder / "progress.json").write_text(json.dumps(progress))
        if run.arm == "rl+dqfd":
            np.savez(folder / "demonstrations.npz", actions=np.zeros(50, dtype=np.int64))
    return study, layout


def test_each_method_uses_the_answers_its_learning_reads(tmp_path):
    study, layout = _trained(tmp_path)
    rows = {r["arm"]: r for r in collect.runs(study, layout, _prices())}
    made = {arm: row["teacher_calls"] for arm, row in rows.items()}
    assert made == {"rl+llm": 990, "rl+placebo": 0, "rl+jsrl": 1000, "rl+dqfd": 1040,
                    "rl+distill": 990, "rl+shield": 990}  # fmt: skip
    used = {arm: (row["used_calls"], row["used_count"]) for arm, row in rows.items()}
    assert used == {
        "rl+llm": (990, EXACT),  # the match term reads every answer
        "rl+placebo": (0, EXACT),
        "rl+jsrl": (120, EXACT),  # the guided decisions (the cache answered none here)
        "rl+dqfd": (50, EXACT),  # the demonstrations only
        "rl+distill": (300, AT_MOST),  # lambda_t > 0 over the first 0.3 of the 1,000 steps
        "rl+shield": (990, EXACT),
    }
    prices = _prices()
    tokens = prices.tokens["highway", "full"]
    expected = counterfactual(50, tokens, prices.price, prices.teacher).cost_usd
    assert rows["rl+dqfd"]["used_cost_usd"] == pytest.approx(expected)
    assert rows["rl+dqfd"]["used_cost_usd"] < rows["rl+dqfd"]["teacher_cost_usd"] / 10


def test_a_guided_step_the_cache_may_have_answered_makes_the_count_a_bound(tmp_path):
    study, layout = _trained(tmp_path, guided_cache=5)
    jsrl = next(r for r in collect.runs(study, layout, None) if r["arm"] == "rl+jsrl")
    assert (jsrl["used_calls"], jsrl["used_count"]) == (120, AT_MOST)


def test_a_combination_uses_the_union_of_its_parts():
    from trainer.config import TrainConfig

    match = TrainConfig(shaping="oracle", demonstrations=50, distill_weight=1.0, timesteps=STEPS)
    assert used_calls(match, {}, 990, 50).calls == 1040  # every step, and the demonstrations
    both = TrainConfig(jump_start=5, distill_weight=1.0, timesteps=STEPS)  # guided inside window
    assert used_calls(both, {"guided": 120}, 990).calls == 500
    jsrl = TrainConfig(jump_start=5, timesteps=STEPS)
    assert used_calls(jsrl, {"guided": 2000}, 990).calls == 990  # never above the calls made
    with pytest.raises(ValueError, match="calls must be >= 0"):
        used_calls(match, {}, -1)


def test_the_cost_table_shows_calls_made_and_used_and_a_row_for_the_placebo(tmp_path):
    study, layout = _trained(tmp_path)
    prices = _prices()
    costs = {c["arm"]: c for c in collect.arm_costs(study, collect.runs(study, layout, prices),
                                                      prices)}  # fmt: skip
    assert set(costs) == set(ARMS)
    placebo = costs["rl+placebo"]
    assert placebo["teacher_calls_per_run"] == 0 and placebo["used_calls_per_run"] == 0
    assert placebo["total_cost_usd"] == 0 and placebo["used_total_cost_usd"] == 0
    assert costs["rl+dqfd"]["teacher_calls_per_run"] == 1040
    assert costs["rl+dqfd"]["used_calls_per_run"] == 50
    assert costs["rl+distill"]["used_count"] == AT_MOST
    path = collect.write_csv(list(costs.values()), tmp_path / "costs.csv",
                             report_module.COST_COLUMNS)  # fmt: skip
    header = path.read_text().splitlines()[0].split(",")
    assert {"used_calls_per_run", "used_count", "used_cost_per_run_usd"} <= set(header)
    lines = report_module._cost_lines(study, list(costs.values()), prices)
    text = "\n".join(lines)
    assert "teacher calls the method uses per run" in text and "calls made per run" in text
    distill = next(line for line in lines if line.startswith("| highway | rl+distill |"))
    assert "| ≤ 300 |" in distill
    assert "| highway | rl+placebo | 1 | 0 |" in text
    assert "asked at steps whose answers they" in text  # why the two differ
