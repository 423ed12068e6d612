"""The study's PNG figures: learning curves against env steps, and one panel per metric.

* :func:`curve` -- one run's episode returns against env steps, read by ``trainer.plots`` from
  the run's SB3 ``Monitor`` files (several sub-env files merged in wall-clock order).
* :func:`learning_curves` -- per arm the mean over its seeds and a min..max band
  (``trainer.plots.plot_learning_curves``, the one learning-curve drawer of the trainer).
* :func:`metric_panels` -- per metric a small panel: per arm its per-seed values as dots and the
  mean with its 95% bootstrap interval as an error bar (:class:`~trainer.study.stats.ArmStat`).

Drawn on ``matplotlib.figure.Figure`` directly (no pyplot state, no display needed).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from trainer import plots
from trainer.study.stats import METRICS, ArmStat

log = logging.getLogger(__name__)

DPI = 100
PANEL_SIZE = (2.7, 2.5)  # [in] width, height of one metric panel
PANELS_PER_ROW = 4


def curve(run: Path, window: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(env steps at the end of each finished episode, its env return averaged over the last
    ``window`` episodes) of a training run directory; empty arrays if no episode finished."""
    return plots.smoothed_curve(plots.load_monitor(Path(run)), window)


def learning_curves(
    runs: Mapping[str, Sequence[Path]],
    path: Path,
    *,
    title: str,
    points: int = 100,
    window: int = 20,
) -> Path:
    """Per arm (``runs``: arm -> its training run dirs, one per seed) the rolling mean of the
    episode env return over ``window`` episodes, each run interpolated onto ``points`` env steps
    over the range all its arm's runs reached, drawn as the mean over seeds and a min..max band.

    Runs with no finished episode are skipped. If no run has one, the PNG says so (the report
    keeps its figure) and a warning is logged. Returns ``path``.
    """
    path = Path(path)
    drawn = plots.plot_learning_curves(runs, path, window=window, title=title, points=points)
    if drawn is None:
        log.warning("no run of %s has a finished episode; %s says so", sorted(runs), path)
        fig = Figure(figsize=(7.0, 4.2), layout="constrained")
        ax = fig.add_subplot()
        ax.text(0.5, 0.5, "no run has a finished episode yet", ha="center", va="center")
        ax.set_axis_off()
        ax.set_title(f"{title}: learning curves" if title else "learning curves")
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=DPI)
    return path


def _ordered(stats: Sequence[ArmStat]) -> tuple[list[str], list[str]]:
    """The metrics and the arms, each in the order they first appear."""
    metrics = list(dict.fromkeys(s.metric for s in stats))
    arms = list(dict.fromkeys(s.arm for s in stats))
    return metrics, arms


def _seed_offsets(n: int, spread: float = 0.3) -> np.ndarray:
    """x offsets that spread ``n`` dots evenly left of an arm's position (no random jitter)."""
    if n <= 1:
        return np.full(n, -spread / 2)
    return np.linspace(-spread, 0.0, n) - 0.05


def metric_panels(stats: Sequence[ArmStat], path: Path, *, title: str) -> Path:
    """One small panel per metric of ``stats``: per arm its per-seed values (dots, left) and the
    mean with its interval (error bar, right). A reference arm (no training seeds) has only the
    error bar. Labels come from :data:`~trainer.study.stats.METRICS`. Returns ``path``."""
    if not stats:
        raise ValueError("metric_panels needs at least one ArmStat")
    metrics, arms = _ordered(stats)
    by_key = {(s.metric, s.arm): s for s in stats}
    cols = min(PANELS_PER_ROW, len(metrics))
    rows = math.ceil(len(metrics) / cols)
    width = max(PANEL_SIZE[0] * cols, 0.6 * len(arms) * cols)
    fig = Figure(figsize=(width, PANEL_SIZE[1] * rows + 0.4), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    for i, metric in enumerate(metrics):
        ax = axes[i // cols][i % cols]
        for x, arm in enumerate(arms):
            stat = by_key.get((metric, arm))
            if stat is None:
                continue
            color = plots.color(arm) or "tab:gray"
            per_seed = np.array(list(stat.per_seed.values()), dtype=float)
            ax.scatter(x + _seed_offsets(per_seed.size), per_seed, s=14, color=color, alpha=0.7)
            iv = stat.interval
            if not math.isnan(iv.point):
                err = [[iv.point - iv.low], [iv.high - iv.point]]
                ax.errorbar(x + 0.15, iv.point, yerr=err, fmt="D", ms=5, capsize=3, color=color)
        label = METRICS.get(metric, (metric, True))[0]
        ax.set_title(label, fontsize=9)
        ax.set_xticks(range(len(arms)), arms, rotation=30, ha="right", fontsize=8)
        ax.set_xlim(-0.6, len(arms) - 0.4)
        ax.tick_params(axis="y", labelsize=8)
        ax.grid(axis="y", alpha=0.3)
    for j in range(len(metrics), rows * cols):
        axes[j // cols][j % cols].set_axis_off()
    what = "dots: per-seed means; diamond and bar: mean over seeds with its 95% bootstrap interval"
    fig.suptitle(f"{title}\n{what}" if title else what, fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path
