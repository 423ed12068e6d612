"""The outputs of an evaluation: the Markdown table, the CSVs, ``results.md`` and the figures."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path

from common.files import write_atomically
from oracle_service.contract.schemas import ACTION_NAMES
from trainer.envs import EnvConfig
from trainer.evaluation.results import EPISODE_METRIC, METRICS, EpisodeResult, PolicySummary
from trainer.evaluation.runs import Run


def _fmt(value: float, metric: str) -> str:
    if math.isnan(value):
        return "-"
    if metric in ("success_rate", "collision_rate", "agreement"):
        return f"{value:.0%}"
    return f"{value:.2f}"


def format_table(summaries: Sequence[PolicySummary], shield: bool = False) -> str:
    """A markdown table of the summaries, one row per policy (``shield``: with the shield's
    interventions per episode)."""
    header = ["policy", "runs", "episodes", *METRICS.values()]
    header += ["shield interventions per episode"] * shield
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for s in summaries:
        cells = [s.policy, str(s.runs), str(s.episodes)]
        for metric in METRICS:
            cell = _fmt(getattr(s, metric), metric)
            if metric == "mean_return":
                cell += f" ± {s.std_return:.2f}"
            cells.append(cell)
        cells += [f"{s.shield_interventions:.2f}"] * shield
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def curve_runs(runs: Mapping[str, Sequence[Run]]) -> tuple[dict[str, list[Path]], list[Path]]:
    """The runs whose learning curves can be drawn (policy -> run dirs with SB3 Monitor logs)
    and those left out (a committed model directory has ``model.zip`` and ``config.json``
    only)."""
    from trainer.plots import has_monitor

    drawn: dict[str, list[Path]] = {}
    left_out = []
    for policy, policy_runs in runs.items():
        for run in policy_runs:
            if has_monitor(run.path):
                drawn.setdefault(policy, []).append(run.path)
            else:
                left_out.append(run.path)
    return drawn, left_out


def write_csv(summaries: Sequence[PolicySummary], path: Path) -> Path:
    """``results.csv``: one row per policy; written whole or not at all (a study counts an
    evaluation done once its ``results.csv`` and ``episodes.csv`` exist)."""
    fields = [f.name for f in dataclasses.fields(PolicySummary)]
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=fields)
    writer.writeheader()
    writer.writerows(dataclasses.asdict(s) for s in summaries)
    write_atomically(Path(path), text.getvalue())
    return Path(path)


def write_episodes_csv(results: Sequence[EpisodeResult], path: Path) -> Path:
    """``episodes.csv``: one row per episode; written whole or not at all, as ``results.csv``."""
    fields = [f.name for f in dataclasses.fields(EpisodeResult) if f.name != "actions"]
    extra = ["success", "agreement", "lane_changes_per_min", "flips_per_min", "actions"]
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=fields + extra)
    writer.writeheader()
    for r in results:
        row = {name: getattr(r, name) for name in fields + extra[:-1]}
        row["actions"] = " ".join(ACTION_NAMES[a] for a in r.actions)
        writer.writerow(row)
    write_atomically(Path(path), text.getvalue())
    return Path(path)


def write_markdown(
    summaries: Sequence[PolicySummary],
    path: Path,
    *,
    env_config: EnvConfig,
    env_origin: str,
    episodes: int,
    seed0: int,
    oracle_url: str,
    runs: Mapping[str, Sequence[Run]],
    prompt: str | None = "full",
    oracle_chain: Sequence[str] | None = None,
    figures: Sequence[Path] = (),
    videos: Sequence[str] = (),
    shield: bool = False,
) -> Path:
    path = Path(path)
    lines = [
        f"# Evaluation on {env_config.env_id}",
        "",
        f"- environment: `{env_config.env_id}` ({env_origin})",
        f"- env config: `{env_config.to_json()}`",
        f"- episodes: {episodes} per run, seeds {seed0}..{seed0 + episodes - 1} "
        "(`env.reset(seed=seed0 + k)`), the same for every policy",
        f"- oracle: {oracle_url}, chain {','.join(oracle_chain) if oracle_chain else 'unknown'}, "
        f"prompt {prompt or 'default'} (asked at every decision of every policy)",
    ]
    for policy, policy_runs in runs.items():
        if policy_runs:
            names = ", ".join(f"`{r.path}`" for r in policy_runs)
            lines.append(f"- {policy} runs: {names}")
    if shield:
        lines.append(
            "- shield: on: every policy's action passed through `trainer.teaching.shield` before "
            "it was executed (an action the oracle's answer marks unsafe replaced by its "
            "recommendation, or the safest unmarked action); the metrics are those of the "
            "actions executed"
        )
    lines += [
        "",
        format_table(summaries, shield),
        "",
        "Return: highway-env's reward summed over an episode (± std over episodes). Success: "
        "no collision of the ego in the whole episode; collision rate = 1 - success. Mean "
        "speed: ego speed after each decision, averaged over all decisions. Lane changes: "
        "ego lane index changing between consecutive decisions on the same road segment. "
        "Agreement: share of decisions equal to the oracle's recommendation for that state. "
        "Flips: consecutive decisions FASTER->SLOWER or SLOWER->FASTER. Per-minute figures "
        "are per minute of simulated driving.",
    ]
    rel = [p.relative_to(path.parent) if p.is_relative_to(path.parent) else p for p in figures]
    _, no_curves = curve_runs(runs)
    if rel or no_curves:
        lines += ["", "## Figures", ""]
        lines += [f"![{p.stem}]({p.as_posix()})" for p in rel]
    if no_curves:
        names = ", ".join(f"`{p}`" for p in no_curves)
        lines += [
            "",
            f"No learning curve for {names}: no SB3 Monitor log (`monitor/*.monitor.csv`) in "
            "the run directory (a committed model directory keeps `model.zip` and "
            "`config.json` only).",
        ]
    if videos:
        lines += ["", "## Videos", ""]
        for v in videos:
            vp = Path(v)
            shown = vp.relative_to(path.parent) if vp.is_relative_to(path.parent) else vp
            lines.append(f"- [{shown.as_posix()}]({shown.as_posix()})")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_figures(
    results: Sequence[EpisodeResult],
    summaries: Sequence[PolicySummary],
    runs: Mapping[str, Sequence[Run]],
    out: Path,
    window: int = 20,
    title: str = "",
) -> list[Path]:
    """Learning curves (of the runs with Monitor logs, :func:`curve_runs`) and one bar chart
    per metric."""
    from trainer import plots

    written = []
    with_runs, _ = curve_runs(runs)
    if with_runs:
        curve = plots.plot_learning_curves(
            with_runs, out / "learning_curves.png", window=window, title=title
        )
        if curve is not None:
            written.append(curve)
    values = {m: {s.policy: float(getattr(s, m)) for s in summaries} for m in METRICS}
    errors: dict[str, dict[str, float]] = {}
    for metric, attr in EPISODE_METRIC.items():
        errors[metric] = {}
        for s in summaries:
            xs = [getattr(r, attr) for r in results if r.policy == s.policy]
            xs = [x for x in xs if not math.isnan(x)]
            errors[metric][s.policy] = statistics.pstdev(xs) if len(xs) > 1 else 0.0
    written += plots.plot_metric_bars(values, errors, METRICS, out, title=title)
    return written
