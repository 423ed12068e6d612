"""What a study has produced so far, as rows: one per evaluated episode and one per training
run (with its teacher calls and their counterfactual cost), and the CSVs of both."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.files import write_atomically
from oracle_service.contract.schemas import LinkPrice
from trainer.launch import read_progress
from trainer.study.asynchronous import TEACHER_CALLS
from trainer.study.cost import (
    Counterfactual,
    PromptTokens,
    TeacherModel,
    claude_price,
    counterfactual,
    measure,
    sample_observations,
    teacher_oracle,
)
from trainer.study.evaluations import eval_done, evaluations
from trainer.study.layout import Layout, run_done
from trainer.study.spec import Study
from trainer.study.usage import AT_MOST, EXACT, used_calls
from trainer.teaching.demonstrations import FILE as DEMONSTRATIONS

EPISODE_COLUMNS = (  # the study's episodes.csv: who, where, then trainer.evaluate's columns
    "env", "setting", "shield", "arm", "seed", "run", "episode_seed", "decisions", "driving_s",
    "env_return", "success", "crashed", "mean_speed", "lane_changes", "lane_changes_per_min",
    "speed_flips", "flips_per_min", "agreed", "agreement", "shield_interventions", "actions",
    "success_at_speed",  # the report's (trainer.study.composite), where the llm reference is
)  # fmt: skip


def episodes(study: Study, layout: Layout) -> list[dict[str, Any]]:
    """Every finished evaluation's episodes, tagged with env, setting (``val-<setting>`` on a
    ``[choice]``'s validation episodes), shield (whether the shield was on), arm (a reference's
    label for its runs) and training seed (``seed`` is empty for the ``llm`` reference;
    ``episode_seed`` is the env's reset seed)."""
    rows: list[dict[str, Any]] = []
    for ev in evaluations(study):
        folder = layout.evaluation_dir(ev)
        if not eval_done(folder):
            continue
        with (folder / "episodes.csv").open(newline="", encoding="utf-8") as f:
            for row in csv.DictReader(f):
                tagged: dict[str, Any] = {
                    "env": ev.env,
                    "setting": ev.tag,
                    "shield": ev.shield,
                    "arm": ev.arm,
                    "seed": "" if ev.seed is None else ev.seed,
                    "run": ev.name,
                    "episode_seed": row["seed"],
                }
                tagged.update({k: row[k] for k in EPISODE_COLUMNS if k in row and k not in tagged})
                rows.append(tagged)
    return rows


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path, columns: Sequence[str]) -> Path:
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(columns), extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    write_atomically(path, text.getvalue())
    return path


@dataclass(frozen=True)
class Pricing:
    """The counterfactual LLM teacher of a study, its price and the prompt sizes it is priced
    on."""

    teacher: TeacherModel
    price: LinkPrice  # the oracle's price of the teacher's model
    tokens: dict[tuple[str, str], PromptTokens]  # (env, prompt variant) -> measured sizes


def pricing(study: Study) -> Pricing:
    """The study's ``[cost]`` teacher, its price and the prompt sizes of every env, measured on
    ``[cost] samples`` observations (default 200) of its training setting (driven by the
    heuristic, seed 0), all asked of a local oracle (:func:`trainer.study.cost.teacher_oracle`).
    """
    samples = int(study.cost.get("samples", 200))
    fields = {k: v for k, v in study.cost.items() if k in ("model", "latency_s", "max_tokens")}
    n_envs = int(study.runs[0].train.get("n_envs", 1))
    teacher = TeacherModel.for_envs(n_envs, **fields)
    tokens = {}
    with teacher_oracle(teacher) as client:
        price = claude_price(client, teacher.model)
        for env in study.envs():
            config = study.setting_config(env, "train")
            observations = sample_observations(client, config, samples)
            for prompt in study.prompts or (study.prompt,):
                tokens[env, prompt] = measure(client, observations, prompt)
    return Pricing(teacher, price, tokens)


RUN_COLUMNS = (
    "env", "arm", "prompt", "seed", "run", "done", "timesteps", "total", "steps_per_s", "episodes",
    "oracle_asked", "oracle_missed", "oracle_agreement", "teacher_calls", "demo_calls",
    "cache_answers", "surrogate_answers", "deferred_answers", "bootstrap_calls", "ledger_spent_usd",
    "distiller_rounds", "distiller_swaps", "teacher_time_s", "teacher_cost_usd", "used_calls",
    "used_count", "used_time_s", "used_cost_usd",
)  # fmt: skip


def ledger(folder: Path) -> dict[str, Any]:
    """An ``rl+async`` run's ``teacher_calls.json`` (its oracle's ledger); {} before it ends."""
    try:
        return json.loads((folder / TEACHER_CALLS).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def demonstration_calls(folder: Path) -> int:
    """The teacher calls a run's demonstrations made (``demonstrations.npz``: one per step
    recorded, :mod:`trainer.teaching.demonstrations`); 0 without demonstrations."""
    path = folder / DEMONSTRATIONS
    if not path.is_file():
        return 0
    import numpy as np

    with np.load(path) as data:
        return len(data["actions"])


def runs(study: Study, layout: Layout, prices: Pricing | None) -> list[dict[str, Any]]:
    """One row per training run: progress, the shaping's answers by source, and the teacher
    calls priced as LLM calls (``prices``; None: not priced). A run's teacher calls are the
    answers its trainer got from the teacher's link, but for ``rl+async``: its oracle's ledger
    (``teacher_calls.json``), the bootstrap's labels and the background asks, since the trainer
    got its answers from the stand-ins and the cache. A run with demonstrations adds their
    calls (``demo_calls``). An arm that asks no oracle (``rl``, ``rl+placebo``) has no teacher
    calls. ``used_calls``: those of them its method uses (:mod:`trainer.study.usage`; exact or
    at most, ``used_count``), priced the same way."""
    rows = []
    for run in study.runs:
        folder = layout.run_dir(run)
        progress = read_progress(folder)
        sources = progress.get("oracle_sources", {}) or {}
        demo_calls = demonstration_calls(folder)
        training_calls = int(sources.get(study.teacher_link, 0))
        extra: dict[str, Any] = {"demo_calls": demo_calls} if demo_calls else {}
        arm = run.definition
        if arm.asynchronous:
            own = ledger(folder)
            training_calls, demo_calls = int(own.get("calls", 0)), 0
            distiller = own.get("distiller") or {}
            extra = {
                "bootstrap_calls": own.get("bootstrap_calls"),
                "ledger_spent_usd": own.get("spent_usd"),
                "distiller_rounds": distiller.get("rounds"),
                "distiller_swaps": (distiller.get("decisions") or {}).get("swapped", 0),
            }
        calls = training_calls + demo_calls if arm.asks_oracle else 0
        cache = int(sources.get("cache", 0))
        used = used_calls(run.config(folder, None), progress, training_calls, demo_calls, cache)
        row: dict[str, Any] = {
            "env": run.env,
            "arm": run.label,
            "prompt": run.prompt or study.prompt,
            "seed": run.seed,
            "run": run.name,
            "done": run_done(run, folder),
            "timesteps": progress.get("timesteps", 0),
            "total": run.timesteps,
            "steps_per_s": progress.get("steps_per_s"),
            "episodes": progress.get("episodes"),
            "oracle_asked": progress.get("oracle_asked", 0),
            "oracle_missed": progress.get("oracle_missed", 0),
            "oracle_agreement": progress.get("oracle_agreement"),
            "teacher_calls": calls,
            "used_calls": used.calls,
            "used_count": used.count,
            "cache_answers": cache,
            "surrogate_answers": int(sources.get("surrogate", 0)),
            "deferred_answers": int(progress.get("oracle_deferred", 0)),
            **extra,
        }
        if prices is not None and arm.asks_oracle:
            tokens = prices.tokens[run.env, run.prompt or study.prompt]
            cf = counterfactual(calls, tokens, prices.price, prices.teacher)
            row.update(teacher_time_s=cf.time_s, teacher_cost_usd=cf.cost_usd)
            cf = counterfactual(used.calls, tokens, prices.price, prices.teacher)
            row.update(used_time_s=cf.time_s, used_cost_usd=cf.cost_usd)
        rows.append(row)
    return rows


def arm_costs(
    study: Study, run_rows: Sequence[Mapping[str, Any]], prices: Pricing
) -> list[dict[str, Any]]:
    """Per env and arm: teacher calls made and those its method uses (:mod:`trainer.study.
    usage`), with their counterfactual time and cost, per run (mean over its finished runs) and
    in all; the surrogate's fitting labels count once, in both (an ``rl+async`` run's bootstrap
    is in its own calls: every run pays its own). An arm that asks no oracle (``rl``,
    ``rl+placebo``) has a row of 0 calls. ``used_count`` is ``at most`` where any run's count
    is a bound, else ``exact``."""
    out = []
    for env in study.envs():
        here = [run for run in study.runs if run.env == env]
        for label in dict.fromkeys(run.label for run in here):
            first = next(run for run in here if run.label == label)
            tokens = prices.tokens[env, first.prompt or study.prompt]
            done = [r for r in run_rows if r["env"] == env and r["arm"] == label and r["done"]]
            if not done:
                continue
            fit_calls = study.surrogate.labels if first.definition.surrogate else 0

            def priced(calls: int, tokens: PromptTokens = tokens) -> Counterfactual:
                return counterfactual(calls, tokens, prices.price, prices.teacher)

            calls = [int(r["teacher_calls"]) for r in done]
            used = [int(r["used_calls"]) for r in done]
            per_run, used_per_run = priced(round(_mean(calls))), priced(round(_mean(used)))
            fit = priced(fit_calls)
            total, used_total = priced(sum(calls) + fit_calls), priced(sum(used) + fit_calls)
            # The steps the oracle was asked at: the training's and the demonstrations' (each
            # demonstration step is a teacher call, so a share of the training's alone tops 100%).
            asking = first.definition.asks_oracle
            asked = sum(int(r["oracle_asked"]) + int(r.get("demo_calls") or 0) for r in done)
            asked = asked if asking else 0
            bound = any(r["used_count"] == AT_MOST for r in done)
            out.append({
                "env": env,
                "arm": label,
                "runs": len(done),
                "steps_asked": asked,
                "teacher_calls_per_run": _mean(calls),
                "teacher_share": sum(calls) / asked if asked else math.nan,
                "fit_calls": fit_calls,
                "time_per_run_s": per_run.time_s,
                "cost_per_run_usd": per_run.cost_usd,
                "fit_cost_usd": fit.cost_usd,
                "total_calls": sum(calls) + fit_calls,
                "total_time_s": total.time_s,
                "total_cost_usd": total.cost_usd,
                "used_calls_per_run": _mean(used),
                "used_count": AT_MOST if bound else EXACT,
                "used_time_per_run_s": used_per_run.time_s,
                "used_cost_per_run_usd": used_per_run.cost_usd,
                "used_total_calls": sum(used) + fit_calls,
                "used_total_cost_usd": used_total.cost_usd,
            })  # fmt: skip
    return out


def _mean(values: Sequence[int]) -> float:
    return sum(values) / len(values)
