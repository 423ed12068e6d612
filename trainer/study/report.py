"""The report of a study: ``report.md`` with, per env and evaluation setting, the per-seed
values, the means with their 95% intervals, the differences between arms with the probability
of improvement, learning curves and metric panels (``figures/``), the teacher's calls and their
counterfactual cost, and the CSVs behind them (``episodes.csv``, ``runs.csv``, ``costs.csv``)."""

from __future__ import annotations

import datetime as dt
import math
import os
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from trainer.arms import ARMS, REFERENCE, Arm, base_name
from trainer.plots import has_monitor
from trainer.study import collect
from trainer.study.cost import describe
from trainer.study.figures import learning_curves, metric_panels
from trainer.study.runner import Layout, eval_done, evaluations
from trainer.study.spec import Study
from trainer.study.stats import (
    METHOD,
    METRICS,
    ArmStat,
    Interval,
    arm_stats,
    difference,
    probability_of_improvement,
    to_float,
    training_seed,
)


def comparisons(arms: Sequence[str], catalog: Mapping[str, Arm] = ARMS) -> list[tuple[str, str]]:
    """The differences a report shows, ``arm − other`` for each ``other`` of the arm's
    ``compare`` (:class:`trainer.arms.Arm`: ``rl+llm − rl``, ``rl+surrogate − rl+llm``,
    ``rl+surrogate − rl``, ``rl+async − rl+llm``, ...; per prompt variant ``rl+llm/minimal −
    rl``, the other arm's same variant where it has variants), where both arms are there."""
    pairs = []
    for label in arms:
        base, _, variant = label.partition("/")
        if base not in catalog:
            continue  # the reference
        for other in catalog[base].compare:
            if variant and other in catalog and catalog[other].asks_oracle:
                other = f"{other}/{variant}"
            pairs.append((label, other))
    return [(a, b) for a, b in pairs if b in arms]


def noninferiority_lines(
    rows: Sequence[Mapping[str, Any]],
    arms: Sequence[str],
    margins: Mapping[str, tuple[str, float]],
    metric: str = "success",
) -> list[str]:
    """One line per ``arm: (reference, margin)`` of ``margins`` whose arms both have episodes:
    the difference ``arm − reference`` of ``metric`` with its 95% interval, and whether its
    lower end is above ``−margin`` (non-inferiority shown) or not."""
    lines = []
    for label in arms:
        base, _, variant = label.partition("/")
        if base not in margins:
            continue
        reference, margin = margins[base]
        reference += f"/{variant}" if variant else ""
        if reference not in arms:
            continue
        diff = difference(by_seed(rows, label, metric), by_seed(rows, reference, metric))
        if math.isnan(diff.low):
            continue
        shown = diff.low > -margin
        verdict = (
            "**non-inferior** at this margin" if shown else "non-inferiority **not shown**"
        )  # fmt: skip
        lines.append(
            f"- Non-inferiority of {METRICS[metric][0]}, margin {margin * 100:g} points: "
            f"{label} − {reference} = {_interval(diff, metric, True)}; the lower end of the 95% "
            f"interval, {diff.low:+.1%}, is {'above' if shown else 'not above'} "
            f"{-margin:+.0%}: {verdict}."
        )
    return lines


SHARES = {"success", "crashed", "agreement"}  # metrics shown as percentages
COST_COLUMNS = (
    "env", "arm", "runs", "steps_asked", "teacher_calls_per_run", "teacher_share", "fit_calls",
    "time_per_run_s", "cost_per_run_usd", "fit_cost_usd", "total_calls", "total_time_s",
    "total_cost_usd",
)  # fmt: skip


def _fmt(value: float, metric: str) -> str:
    if math.isnan(value):
        return "–"
    return f"{value:.0%}" if metric in SHARES else f"{value:.2f}"


def _interval(interval: Interval, metric: str, signed: bool = False) -> str:
    if math.isnan(interval.point):
        return "–"
    spec = ".0%" if metric in SHARES else ".2f"
    spec = ("+" if signed else "") + spec
    return f"{interval.point:{spec}} [{interval.low:{spec}}, {interval.high:{spec}}]"


def by_seed(rows: Sequence[Mapping[str, Any]], arm: str, metric: str) -> list[list[float]]:
    grouped: dict[int | None, list[float]] = {}
    for row in rows:
        if row["arm"] == arm:
            grouped.setdefault(training_seed(row["seed"]), []).append(to_float(row[metric]))
    return [grouped[s] for s in sorted(grouped, key=lambda s: -1 if s is None else s)]


def _table(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
        *("| " + " | ".join(row) + " |" for row in body),
    ]


def _label(arm: str) -> str:
    if base_name(arm) == REFERENCE:
        return arm.replace(REFERENCE, f"{REFERENCE} (the teacher driving)", 1)
    return arm


def setting_section(
    rows: Sequence[Mapping[str, Any]],
    stats: Mapping[str, list[ArmStat]],
    heading: str,
    noninferiority: Mapping[str, tuple[str, float]] | None = None,
    catalog: Mapping[str, Arm] = ARMS,
) -> list[str]:
    """The tables of one env and setting: per-seed values, means, differences (between the
    arms ``catalog`` says each is compared with), and the non-inferiority lines of
    ``noninferiority`` (arm -> (reference, margin))."""
    metrics = list(stats)
    labels = [METRICS[m][0] for m in metrics]
    arms = [s.arm for s in stats[metrics[0]]]
    lines = [heading, "", "Per training seed (the mean over that run's episodes):", ""]
    body = []
    for arm in arms:
        first = next(s for s in stats[metrics[0]] if s.arm == arm)
        seeds: list[int | None] = [*sorted(first.per_seed)] or [None]
        for seed in seeds:
            cells = [_label(arm), "–" if seed is None else str(seed)]
            for m in metrics:
                s = next(x for x in stats[m] if x.arm == arm)
                cells.append(_fmt(s.interval.point if seed is None else s.per_seed[seed], m))
            body.append(cells)
    lines += _table(["arm", "seed", *labels], body)
    lines += ["", "Mean over seeds with its 95% bootstrap interval (reference: over episodes):"]
    lines += [""]
    body = []
    for arm in arms:
        first = next(s for s in stats[metrics[0]] if s.arm == arm)
        cells = [_label(arm), str(len(first.per_seed) or "–"), str(first.episodes)]
        cells += [_interval(next(x for x in stats[m] if x.arm == arm).interval, m) for m in metrics]
        body.append(cells)
    lines += _table(["arm", "seeds", "episodes", *labels], body)
    pairs = comparisons(arms, catalog)
    if pairs:
        lines += [
            "",
            "Differences (first arm minus second, 95% interval) and the probability that a "
            "seed of the first arm does better than one of the second (P(improvement), by "
            "each metric's better direction):",
            "",
        ]
        body = []
        for a, b in pairs:
            diff = [_interval(difference(by_seed(rows, a, m), by_seed(rows, b, m)), m, True)
                    for m in metrics]  # fmt: skip
            prob = [
                _interval(
                    probability_of_improvement(
                        by_seed(rows, a, m), by_seed(rows, b, m), higher_is_better=METRICS[m][1]
                    ),
                    "success",
                )
                for m in metrics
            ]
            body.append([f"{a} − {b}", *diff])
            body.append([f"P({a} better than {b})", *prob])
        lines += _table(["comparison", *labels], body)
    checks = noninferiority_lines(rows, arms, noninferiority or {})
    if checks:
        lines += ["", *checks]
    return lines


def _cost_lines(
    study: Study, costs: Sequence[Mapping[str, Any]], prices: collect.Pricing
) -> list[str]:
    lines = ["## Teacher calls and what they would cost with an LLM teacher", ""]
    if not costs:
        return [*lines, "No shaped run has finished yet.", ""]
    body = [
        [
            c["env"], c["arm"], str(c["runs"]), f"{c['teacher_calls_per_run']:,.0f}",
            _fmt(c["teacher_share"], "success"), f"{c['fit_calls']:,}",
            f"{c['time_per_run_s'] / 3600:.1f} h", f"${c['cost_per_run_usd']:,.2f}",
            f"{c['total_calls']:,}", f"{c['total_time_s'] / 3600:.1f} h",
            f"${c['total_cost_usd']:,.2f}",
        ]
        for c in costs
    ]  # fmt: skip
    lines += _table(
        ["env", "arm", "runs", "teacher calls per run", "share of steps", "fit labels",
         "teacher time per run", "cost per run", "calls in all", "time in all", "cost in all"],
        body,
    )  # fmt: skip
    lines += ["", describe(prices.teacher, tokens=prices.tokens.values())]
    if any(study.arm(c["arm"]).asynchronous for c in costs):
        lines[-1] += (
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
    if study.shield:
        lines.append(
            "- every run and the reference are evaluated twice: as trained, and with the shield "
            "(`trainer.evaluate --shield`: an action the evaluation oracle marks unsafe is "
            "replaced by its recommendation, or the safest unmarked action); each setting's "
            "tables come in both"
        )
    if study.uses_surrogate:
        s = study.surrogate
        lines.append(
            f"- surrogate: fitted on {s.labels:,} teacher labels, preprocessing "
            f"`{s.preprocessing}`, "
            f"model `{s.model}`, served at min_confidence `{s.min_confidence}`"
        )
    return [*lines, ""]


def _setting_lines(
    study: Study,
    rows: Sequence[Mapping[str, Any]],
    where: tuple[str, str, int, bool],
    figures: Path,
    written: list[Path],
) -> list[str]:
    """The section of one env and setting (``where``: env, setting, episodes per run, shield
    on), its metric panels added to ``written``."""
    env, setting, n, shield = where
    on = ", with the shield" if shield else ""
    heading = f"### {env}, `{setting}` setting{on} ({n} episodes per run)"
    if not rows:
        return [heading, "", "Not evaluated yet.", ""]
    stats = {m: arm_stats(rows, m) for m in METRICS}
    lines = setting_section(rows, stats, heading, study.noninferiority, study.catalog)
    if shield:
        lines += ["", *_interventions(rows)]
    panels = [s for per in stats.values() for s in per]
    name = figures / f"{env}-{setting}{'-shield' if shield else ''}.png"
    path = metric_panels(panels, name, title=f"{env}, {setting}{on}")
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
        body.append([_label(arm), mean, str(len(values))])
    return [
        "The shield's interventions (actions the oracle marked unsafe, replaced before they "
        "were executed), per episode:",
        "",
        *_table(["arm", "interventions per episode", "episodes"], body),
    ]


def write_report(study: Study, layout: Layout) -> list[Path]:
    """Write the report of everything ``study`` has finished so far; returns the paths."""
    out, figures = layout.out, layout.out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    episodes = collect.episodes(study, layout)
    prices = collect.pricing(study)
    run_rows = collect.runs(study, layout, prices)
    costs = collect.arm_costs(study, run_rows, prices)
    written = [
        collect.write_csv(episodes, out / "episodes.csv", collect.EPISODE_COLUMNS),
        collect.write_csv(run_rows, out / "runs.csv", collect.RUN_COLUMNS),
        collect.write_csv(costs, out / "costs.csv", COST_COLUMNS),
    ]
    lines = _header(study, layout, run_rows)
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
                lines += _setting_lines(study, rows, (env, setting, n, shield), figures, written)
    lines += _cost_lines(study, costs, prices)
    lines += ["## Method", "", METHOD, "",
              "Metrics are those of `trainer.evaluate` (per episode; per-minute figures per "
              "minute of simulated driving); agreement is with the evaluation oracle's "
              "teacher on the states each policy visits.", ""]  # fmt: skip
    report = out / "report.md"
    report.write_text("\n".join(lines), encoding="utf-8")
    return [report, *written]
