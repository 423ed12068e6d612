"""PNG figures of an evaluation: learning curves from the runs' Monitor logs and metric bars.

* :func:`load_monitor` reads a run's ``monitor/*.monitor.csv`` (SB3 ``Monitor``: a ``#{...}``
  JSON line, then ``r,l,t`` per finished episode). Several files (one per sub-env of a vector
  env) are merged in wall-clock order ``t``; the x axis is the cumulative episode length, i.e.
  environment timesteps summed over the sub-envs.
* :func:`plot_learning_curves`: one line per policy, the mean over its runs (seeds) of the
  episode return smoothed with a rolling mean, and a band from the lowest to the highest run,
  over the timesteps that all runs of the policy reached.
* :func:`plot_metric_bars`: one PNG per metric, the policies side by side.
* :func:`color`: a policy's colour, its arm's (:mod:`trainer.arms`).

Figures are drawn on ``matplotlib.figure.Figure`` directly (no pyplot state, no display).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from trainer import arms

log = logging.getLogger(__name__)

REFERENCE_COLOR = "tab:orange"  # the teacher driving itself (``llm``)
GRID_POINTS = 200  # x positions the runs of one policy are interpolated onto


def color(policy: str) -> str | None:
    """A policy's colour: its arm's (:data:`trainer.arms.ARMS`; ``rl+llm/minimal`` is
    ``rl+llm``'s), the reference's, or None (matplotlib's next) for another name."""
    base = arms.base_name(policy)
    if base == arms.REFERENCE:
        return REFERENCE_COLOR
    arm = arms.ARMS.get(base)
    return arm.color if arm is not None else None


def has_monitor(run_dir: Path) -> bool:
    """Whether a run directory has SB3 Monitor logs (a committed model directory has none)."""
    return any((Path(run_dir) / "monitor").glob("*.monitor.csv"))


def load_monitor(run_dir: Path) -> pd.DataFrame:
    """A run's finished episodes: columns ``timesteps`` (cumulative), ``r``, ``l``, ``t``."""
    files = sorted((Path(run_dir) / "monitor").glob("*.monitor.csv"))
    if not files:
        raise FileNotFoundError(f"no monitor/*.monitor.csv in run directory {run_dir}")
    frames = []
    for path in files:
        with path.open(encoding="utf-8") as f:
            first = f.readline()
        if not first.startswith("#"):
            raise ValueError(f"{path} is not an SB3 Monitor file (no '#{{...}}' first line)")
        frames.append(pd.read_csv(path, skiprows=1))
    data = pd.concat(frames, ignore_index=True)
    missing = {"r", "l", "t"} - set(data.columns)
    if missing:
        raise ValueError(f"monitor files of {run_dir} lack the columns {sorted(missing)}")
    data = data.sort_values("t", kind="stable").reset_index(drop=True)
    data["timesteps"] = data["l"].cumsum()
    return data


def smoothed_curve(data: pd.DataFrame, window: int) -> tuple[np.ndarray, np.ndarray]:
    """(timesteps, rolling mean of the return over the last ``window`` episodes)."""
    if window < 1:
        raise ValueError(f"smoothing window must be >= 1 episode, got {window}")
    y = data["r"].rolling(window, min_periods=1).mean().to_numpy(dtype=float)
    return data["timesteps"].to_numpy(dtype=float), y


def plot_learning_curves(
    runs: Mapping[str, Sequence[Path]],
    path: Path,
    window: int = 20,
    title: str = "",
    points: int = GRID_POINTS,
) -> Path | None:
    """Learning curves of the policies in ``runs`` (policy -> run dirs), each run interpolated
    onto ``points`` timesteps; None if no run has a finished episode."""
    if points < 1:
        raise ValueError(f"points must be >= 1, got {points}")
    fig = Figure(figsize=(7.0, 4.2), layout="constrained")
    ax = fig.add_subplot()
    drawn = 0
    for policy, dirs in runs.items():
        curves = []
        for run_dir in dirs:
            data = load_monitor(run_dir)
            if data.empty:
                log.warning("run %s has no finished episode in its monitor log; skipped", run_dir)
                continue
            curves.append(smoothed_curve(data, window))
        if not curves:
            continue
        end = min(x[-1] for x, _ in curves)
        start = max(x[0] for x, _ in curves)
        grid = np.linspace(start, end, points) if end > start else np.array([end])
        ys = np.stack([np.interp(grid, x, y) for x, y in curves])
        mean = ys.mean(axis=0)
        label = f"{policy} ({len(curves)} run{'s' if len(curves) != 1 else ''})"
        (line,) = ax.plot(grid, mean, color=color(policy), label=label,
                          marker="o" if len(grid) == 1 else None)  # fmt: skip
        if len(curves) > 1:
            band = line.get_color()  # the line's, also where matplotlib picked it
            ax.fill_between(grid, ys.min(axis=0), ys.max(axis=0), color=band, alpha=0.25)
        drawn += 1
    if not drawn:
        return None
    ax.set_xlabel("environment timesteps")
    ax.set_ylabel(f"episode env return (Monitor, mean of last {window})")
    what = "learning curves: mean over runs, band = min..max"
    ax.set_title(f"{title}\n{what}" if title else what, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def plot_metric_bars(
    values: Mapping[str, Mapping[str, float]],
    errors: Mapping[str, Mapping[str, float]],
    labels: Mapping[str, str],
    out_dir: Path,
    title: str = "",
) -> list[Path]:
    """One bar chart per metric: ``values[metric][policy]``, error bars from ``errors``.

    ``labels[metric]`` is the axis label (with units). Returns the PNGs written, one per metric,
    named ``bars_<metric>.png``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for metric, per_policy in values.items():
        policies = list(per_policy)
        heights = [per_policy[p] for p in policies]
        err = [errors.get(metric, {}).get(p, 0.0) for p in policies]
        fig = Figure(figsize=(1.6 + 1.2 * len(policies), 3.6), layout="constrained")
        ax = fig.add_subplot()
        kwargs: dict[str, Any] = {"capsize": 4} if any(err) else {}
        bars = ax.bar(
            policies,
            heights,
            yerr=err if any(err) else None,
            color=[color(p) or "tab:gray" for p in policies],
            **kwargs,
        )
        ax.bar_label(bars, fmt="%.2f", padding=2)
        ax.set_ylabel(labels.get(metric, metric))
        ax.set_title(title or metric)
        ax.margins(y=0.15)
        ax.grid(axis="y", alpha=0.3)
        path = out_dir / f"bars_{metric}.png"
        fig.savefig(path, dpi=120)
        written.append(path)
    return written
