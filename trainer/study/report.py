"""The report of a study: ``report.md`` with, per env and evaluation setting, the per-seed
values, the means with their 95% intervals, the differences between arms with the probability
of improvement (paired by episode seed where both arms met the same episodes), success at speed
beside success wherever the ``llm`` reference drove the same episodes, learning curves and
metric panels (``figures/``), the teacher's calls and their counterfactual cost, and the CSVs
behind them (``episodes.csv``, ``runs.csv``, ``costs.csv``); for a study with a ``[choice]``
also its Choice (the validation figures) and Targets sections (:mod:`trainer.study.sections`);
every setting's section where both ``rl+llm`` and ``rl+placebo`` drove (``[choice] also_test``)
starts with their paired difference."""

from __future__ import annotations

import datetime as dt
import math
import os
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from trainer.arms import REFERENCE
from trainer.plots import has_monitor
from trainer.study import collect, composite, confirmation, sections
from trainer.study.cost import describe
from trainer.study.evaluations import eval_done, evaluations
from trainer.study.figures import learning_curves, metric_panels
from trainer.study.layout import Layout
from trainer.study.paired import PAIRED_METHOD
from trainer.study.spec import Study
from trainer.study.stats import METHOD, METRICS, arm_stats, to_float
from trainer.study.tables import (
    comparisons,
    fmt,
    label,
    noninferiority_lines,
    setting_section,
    table,
)
from trainer.study.usage import AT_MOST

__all__ = ["comparisons", "mark", "metrics_of", "noninferiority_lines", "write_report"]

COST_COLUMNS = (
    "env", "arm", "runs", "steps_asked", "teacher_calls_per_run", "teacher_share", "fit_calls",
    "time_per_run_s", "cost_per_run_usd", "fit_cost_usd", "total_calls", "total_time_s",
    "total_cost_usd", "used_calls_per_run", "used_count", "used_time_per_run_s",
    "used_cost_per_run_usd", "used_total_calls", "used_total_cost_usd",
)  # fmt: skip
# Why the calls a method uses differ from those its runs made (trainer.study.usage).
USED_CALLS = (
    "Calls made are the answers the runs got from the teacher and paid for: every arm that asks "
    "the oracle asks it at every training step (and a run with demonstrations at each of their "
    "steps). The calls the method uses are those whose answers its learning reads "
    "(`trainer.study.usage`): every one for the match term, the look-back advice and the "
    "shield; for the jump-start only the decisions its guide drove (`guided` in the run's "
    "progress.json); for demonstrations only the demonstration steps; for distillation only "
    "the steps collected while its weight lambda_t is above 0, the first `teach_fraction` of "
    "the run. The two differ because those methods' runs asked at steps whose answers they "
    "never read: a run that asked only where its method reads would pay the second figure. "
    "A figure marked ≤ is a bound: a transition of the distillation's window may leave the "
    "replay buffer, or never be sampled, before lambda_t reaches 0, and a guided decision "
    "the oracle's cache answered was not paid. An arm that asks no oracle shows 0."
)
Group = tuple[Any, Any, Any]  # (env, setting, shield) of episode rows


def mark(
    rows: Sequence[Mapping[str, Any]],
) -> tuple[list[dict[str, Any]], dict[Group, str]]:
    """The episode rows (in their order), those of every (env, setting, shield) in which the
    ``llm`` reference drove with ``success_at_speed`` (:func:`trainer.study.composite.
    mark_success_at_speed`); and per group where it could not be marked, why."""
    groups: dict[Group, list[int]] = {}
    for i, row in enumerate(rows):
        groups.setdefault((row["env"], row["setting"], row["shield"]), []).append(i)
    out = [dict(row) for row in rows]
    notes = {}
    for key, index in groups.items():
        group = [rows[i] for i in index]
        if not any(row["arm"] == REFERENCE for row in group):
            continue
        try:
            marked = composite.mark_success_at_speed(group)
        except ValueError as exc:
            notes[key] = str(exc)
            continue
        for i, row in zip(index, marked, strict=True):
            out[i] = row
    return out, notes


def metrics_of(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The report's metrics of these rows: success at speed beside success where marked."""
    metrics = list(METRICS)
    if rows and all(composite.SUCCESS_AT_SPEED in row for row in rows):
        metrics.insert(metrics.index("success") + 1, composite.SUCCESS_AT_SPEED)
    return metrics


def _cost_lines(
    study: Study, costs: Sequence[Mapping[str, Any]], prices: collect.Pricing
) -> list[str]:
    lines = ["## Teacher calls and what they would cost with an LLM teacher", ""]
    if not costs:
        return [*lines, "No run has finished yet.", ""]
    body = []
    for c in costs:
        at_most = "≤ " if c["used_count"] == AT_MOST else ""
        body.append([
            c["env"], c["arm"], str(c["runs"]), f"{c['teacher_calls_per_run']:,.0f}",
            fmt(c["teacher_share"], "success"), f"{c['fit_calls']:,}",
            f"{c['time_per_run_s'] / 3600:.1f} h", f"${c['cost_per_run_usd']:,.2f}",
            f"{at_most}{c['used_calls_per_run']:,.0f}",
            f"{at_most}${c['used_cost_per_run_usd']:,.2f}",
            f"{c['total_calls']:,}", f"{c['total_time_s'] / 3600:.1f} h",
            f"${c['total_cost_usd']:,.2f}", f"{at_most}{c['used_total_calls']:,}",
            f"{at_most}${c['used_total_cost_usd']:,.2f}",
        ])  # fmt: skip
    lines += table(
        ["env", "arm", "runs", "teacher calls made per run", "share of steps", "fit labels",
         "teacher time per run", "cost per run", "teacher calls the method uses per run",
         "their cost per run", "calls made in all", "time in all", "cost in all",
         "calls used in all", "their cost in all"],
        body,
    )  # fmt: skip
    lines += ["", describe(prices.price, prices.teacher, tokens=prices.tokens.values())]
    lines += ["", USED_CALLS]
    if study.references:
        lines[-3] += (
            " The reference runs' teacher calls were made by the study that trained them "
            "(its runs.csv); this one only evaluated them."
        )
    if any(study.arm(c["arm"]).asynchronous for c in costs):
        lines[-3] += (
            " An rl+async run's teacher calls are its own oracle's ledger (`teacher_calls.json`"
            ": its bootstrap labels and the background asks, each run paying its own "
            "bootstrap), not its trainer's answers, which came from the stand-ins and the "
            "cache; of its teacher time only the bootstrap's is on the training's path, the "
            "rest runs in the background while it trains."
        )
    return [*lines, ""]


def _header(study: Study, layout: Layout, run_rows: Sequence[Mapping[str, Any]]) -> list[str]:
    done = sum(bool(r["done"]) for r in run_rows)
    evs = evaluations(study)
    evaluated = sum(eval_done(layout.evaluation_dir(e)) for e in evs)
    lines = [
        f"# Study `{study.name}`",
        "",
        f"- written {dt.datetime.now().astimezone():%Y-%m-%d %H:%M %Z} on {platform.node()} "
        f"({platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()})",
        f"- teacher: `{study.teacher}`; training runs done: {done} of {len(run_rows)}; "
        f"evaluations done: {evaluated} of {len(evs)}",
        f"- held-out evaluation episodes: setting `train` seeds from {study.eval_seed0('train')}, "
        f"setting `dilu` from {study.eval_seed0('dilu')} (training episodes: the first of a run "
        "is `reset(seed=training seed)`, the others follow the env's own generator)",
    ]
    for env in study.envs():
        runs = [r for r in study.runs if r.env == env]
        arms = ", ".join(f"{a} ({sum(r.label == a for r in runs)} seeds)"
                         for a in dict.fromkeys(r.label for r in runs))  # fmt: skip
        episodes = ", ".join(f"{n} in `{s}`" for s, n in study.settings_of(env).items())
        lines.append(
            f"- `{env}`: {arms}; {runs[0].timesteps:,} steps per run; env "
            f"`{runs[0].env_config.to_json()}`; episodes per run: {episodes}"
        )
    if study.fake_profile is not None:
        lines.append(
            f"- the teacher is a fake: `fakes.teacher`'s `{study.fake_profile}` profile behind "
            "a fake Anthropic Messages API on loopback, the offline stand-in for a real LLM "
            "(it decides from the prompt text alone); latency "
            f"{study.teacher_latency_s:g} s for every oracle but the rl+async runs'"
        )
    if study.uses_async:
        a = study.async_spec
        latency = f"{a.latency_s:g} s teacher, " if study.fake_profile is not None else ""
        lines.append(
            f"- rl+async: each run its own oracle, chain `cache,surrogate,{study.teacher_link},"
            f"heuristic` in async mode ({latency}stand-ins answer at once, the teacher labels "
            f"in the background); {a.bootstrap:,} bootstrap labels of a budget of {a.calls:,} "
            f"calls per run, raised by equal shares every {a.tranche_every:,} steps; "
            f"surrogate served at min_confidence {a.min_confidence:g}, refitted by the "
            f"distiller (`{a.model}`) every {a.distill_every:,} new labels"
        )
    if study.agreement == "heuristic":
        lines.append(
            "- agreement: the trained runs' and the committed references' is with the heuristic "
            "(`[evaluation] agreement`: their evaluations ask a `cache,heuristic` oracle, not "
            "the teacher), the llm reference's with the teacher itself (1 by definition)"
        )
    if study.shield:
        lines.append(
            "- every run and the reference are evaluated twice: as trained, and with the shield "
            "(`trainer.evaluate --shield`: an action the evaluation oracle marks unsafe is "
            "replaced by its recommendation, or the safest unmarked action); each setting's "
            "tables come in both"
        )
    for ref in study.references:
        where = sorted({str(r.path.parent) for r in ref.runs})
        trained = {r.path.name: r for r in ref.runs}
        lines.append(
            f"- `{ref.label}`: committed runs of another study ({', '.join(where)}: "
            f"{', '.join(trained)}), evaluated here as policy `{ref.runs[0].policy}`, not "
            f"trained by this study (seeds {', '.join(str(r.seed) for r in ref.runs)})"
            + (f"; {ref.note}" if ref.note else "")
            + "; in the `train` setting they drive this study's training setting"
        )
    if study.uses_surrogate:
        s = study.surrogate
        lines.append(
            f"- surrogate: fitted on {s.labels:,} teacher labels, preprocessing "
            f"`{s.preprocessing}`, "
            f"model `{s.model}`, served at min_confidence `{s.min_confidence}`"
        )
    return [*lines, ""]


def _block(
    study: Study,
    rows: Sequence[Mapping[str, Any]],
    heading: str,
    figure: Path,
    written: list[Path],
    note: str | None = None,
) -> list[str]:
    """The section of one env and setting (the tables, the shield's interventions where it was
    on, the metric panels ``figure``, added to ``written``); ``note``: why success at speed is
    not in it, if it is not."""
    if not rows:
        return [heading, "", "Not evaluated yet.", ""]
    stats = {m: arm_stats(rows, m) for m in metrics_of(rows)}
    lines = setting_section(
        rows, stats, heading, study.noninferiority, study.catalog, study.references
    )
    shown = {row["arm"] for row in rows}
    for ref in (r for r in study.references if r.label in shown):
        said = f"; {ref.note}" if ref.note else ""
        lines += ["", f"`{ref.label}`: committed runs of another study, evaluated here{said}."]
    if note:
        lines += ["", f"Success at speed is not computed here: {note}"]
    if any(row["shield"] for row in rows):
        lines += ["", *_interventions(rows)]
    panels = [s for per in stats.values() for s in per]
    path = metric_panels(panels, figure, title=heading.removeprefix("### "))
    written.append(path)
    return [*lines, "", f"![metrics](figures/{path.name})", ""]


def _interventions(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The shield's interventions per episode, per arm (mean over its episodes)."""
    by_arm: dict[str, list[float]] = {}
    for row in rows:
        by_arm.setdefault(row["arm"], []).append(to_float(row.get("shield_interventions")))
    body = []
    for arm, values in by_arm.items():
        known = [v for v in values if not math.isnan(v)]
        mean = f"{sum(known) / len(known):.2f}" if known else "–"
        body.append([label(arm), mean, str(len(values))])
    return [
        "The shield's interventions (actions the oracle marked unsafe, replaced before they "
        "were executed), per episode:",
        "",
        *table(["arm", "interventions per episode", "episodes"], body),
    ]


def write_report(study: Study, layout: Layout) -> list[Path]:
    """Write the report of everything ``study`` has finished so far; returns the paths."""
    out, figures = layout.out, layout.out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    study = confirmation.confirmed(study, layout)
    episodes, notes = mark(collect.episodes(study, layout))
    prices = collect.pricing(study)
    run_rows = collect.runs(study, layout, prices)
    costs = collect.arm_costs(study, run_rows, prices)
    written = [
        collect.write_csv(episodes, out / "episodes.csv", collect.EPISODE_COLUMNS),
        collect.write_csv(run_rows, out / "runs.csv", collect.RUN_COLUMNS),
        collect.write_csv(costs, out / "costs.csv", COST_COLUMNS),
    ]
    lines = _header(study, layout, run_rows)

    def block(rows: Sequence[Mapping[str, Any]], heading: str, name: str) -> list[str]:
        note = notes.get((rows[0]["env"], rows[0]["setting"], rows[0]["shield"])) if rows else None
        return _block(study, rows, heading, figures / name, written, note)

    if study.choice is not None:
        lines += sections.choice_lines(study, confirmation.read(study, layout), episodes, block)
    for env in study.envs():
        lines += [f"## {env}", ""]
        curves: dict[str, list[Path]] = {}
        for r in (r for r in study.runs if r.env == env):
            if has_monitor(layout.run_dir(r)):
                curves.setdefault(r.label, []).append(layout.run_dir(r))
        if curves:
            path = learning_curves(curves, figures / f"{env}-learning.png",
                                   title=f"{env}, training")  # fmt: skip
            written.append(path)
            lines += [f"![learning curves](figures/{path.name})", ""]
        for setting, n in study.settings_of(env).items():
            for shield in (False, True) if study.shield else (False,):
                key = (env, setting, shield)
                rows = [r for r in episodes if (r["env"], r["setting"], r["shield"]) == key]
                on = ", with the shield" if shield else ""
                heading = f"### {env}, `{setting}` setting{on} ({n} episodes per run)"
                section = block(rows, heading, f"{env}-{setting}{'-shield' if shield else ''}.png")
                # match − placebo first: how much of the match term's gain is the teacher's
                # information, in this setting (tested there by [choice] also_test)
                placebo = sections.placebo_lines(rows, f"on these test episodes{on}")
                lines += [*section[:2], *placebo, *section[2:]]
    if study.chosen is not None:
        lines += sections.target_lines(study, episodes)
    lines += _cost_lines(study, costs, prices)
    lines += ["## Method", "", METHOD, "", PAIRED_METHOD, "", composite.DEFINITION, "",
              "Metrics are those of `trainer.evaluate` (per episode; per-minute figures per "
              "minute of simulated driving); agreement is with the evaluation oracle's "
              "teacher on the states each policy visits.", ""]  # fmt: skip
    report = out / "report.md"
    report.write_text("\n".join(lines), encoding="utf-8")
    return [report, *written]
