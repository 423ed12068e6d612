"""Evaluate MACBF against the LQR controller: ``python -m macbf.evaluate [--option value ...]``.

For every scenario family (``random``, ``circle``, ``polygon``), agent count N and controller
(``lqr``, ``macbf``, ``macbf+refine``) it runs the same seeded episodes and reports the metrics
of the original ``evaluate.py``:

* **safety ratio**: per step, the share of agents in no pair (over all agents) closer than
  ``check_dist`` or within ``check_ttc`` of a collision; pooled over steps and episodes;
* **goal reach**: share of agents ending within ``goal_tol`` of their goal (the original's
  "reward distance" is ``reward_scale`` times this; both are in the table);
* **distance error**: mean final distance to the goal.

An episode ends after its step budget or once the mean goal distance is below
``eval_stop_dist``. Writes ``results.md``, ``results.csv``, ``policy_vs_lqr.md`` / ``.csv``
(is the learned policy alone safer than LQR, per scenario and N: :mod:`macbf.comparison`),
``safety_vs_n.png``, one trajectory PNG per scenario family and an animated GIF into
``out_dir``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from common.cli import add_arguments, from_args
from macbf import comparison, core, tables
from macbf.config import EvalConfig, MethodConfig, RolloutConfig, method_fields
from macbf.train import resolve_device

log = logging.getLogger(__name__)

COLUMNS = (
    "scenario",
    "N",
    "policy",
    "episodes",
    "safety_ratio",
    "goal_reach",
    "reward_dist",
    "dist_error",
    "seconds",
)


@dataclass
class Episode:
    """Outcome of one episode of one controller."""

    safe_sum: float  # sum over steps of the per-step safety ratio
    steps: int  # steps run
    goal_reach: float  # share of agents within goal_tol at the end
    dist_error: float  # [m] mean final goal distance
    trajectory: Tensor | None = None  # [T + 1, N, 4] when kept
    unsafe: Tensor | None = None  # [T, N] bool when kept


def load_networks(
    path: str | Path, cfg: MethodConfig, device: torch.device | str = "cpu"
) -> tuple[core.CBFNet, core.PolicyNet]:
    """The CBF and policy of a checkpoint written by :mod:`macbf.train`, in eval mode."""
    ckpt = torch.load(path, map_location=device, weights_only=False)
    stored = ckpt.get("method", {})
    for key in ("dist_min", "obs_radius", "top_k", "gain_min", "gain_span"):
        if key in stored and stored[key] != getattr(cfg, key):
            log.warning(
                "checkpoint %s has %s=%s, evaluating with %s",
                path,
                key,
                stored[key],
                getattr(cfg, key),
            )
    cbf, policy = core.make_networks(cfg)
    cbf.load_state_dict(ckpt["cbf"])
    policy.load_state_dict(ckpt["policy"])
    return cbf.to(device).eval(), policy.to(device).eval()


def run_episode(
    controller: str,
    s: Tensor,
    g: Tensor,
    cfg: RolloutConfig,
    steps: int,
    cbf: core.CBFNet | None = None,
    policy: core.PolicyNet | None = None,
    keep: bool = False,
) -> Episode:
    """Roll ``controller`` out from ``(s, g)`` and measure it after every step."""
    safe_sum, traj, unsafe = 0.0, [s], []
    t = 0
    for t in range(1, steps + 1):  # noqa: B007 (t is the step count after the loop)
        a = core.act(controller, s, g, cfg, cbf, policy)
        s = core.euler_step(s, a, cfg.dt)
        bad = core.unsafe_agents(s, cfg.check_dist, cfg.check_ttc)
        safe_sum += 1.0 - float(bad.float().mean())
        if keep:
            traj.append(s)
            unsafe.append(bad)
        if float(core.goal_distances(s, g).mean()) < cfg.eval_stop_dist:
            break
    d = core.goal_distances(s, g)
    return Episode(
        safe_sum=safe_sum,
        steps=t,
        goal_reach=float((d < cfg.goal_tol).float().mean()),
        dist_error=float(d.mean()),
        trajectory=torch.stack(traj).cpu() if keep else None,
        unsafe=torch.stack(unsafe).cpu() if keep else None,
    )


def scenario(kind: str, n: int, cfg: RolloutConfig, seed: int) -> tuple[Tensor, Tensor]:
    """The seeded scenario ``seed`` of family ``kind`` with ``n`` agents."""
    gen = torch.Generator().manual_seed(seed)
    if kind == "random":
        return core.random_scenario(n, cfg, gen, min_dist=cfg.spawn_factor * cfg.dist_min)
    return core.structured_scenario(kind, n, cfg.structured_spacing, gen, cfg.polygon_sides)


def episodes_for(n: int, cfg: EvalConfig) -> int:
    """Episodes per (scenario, N): ``episodes``, fewer at large N (``agent_budget`` agents)."""
    return max(1, min(cfg.episodes, cfg.agent_budget // n))


def measure(
    kind: str,
    n: int,
    controller: str,
    seeds: Sequence[int],
    cfg: RolloutConfig,
    cbf: core.CBFNet | None,
    policy: core.PolicyNet | None,
) -> dict[str, Any]:
    """One table row: ``controller`` on one episode of each seed. Safety is pooled over all
    steps of all episodes; ``episode_safety`` keeps each episode's own, in seed order."""
    device = resolve_device(cfg.device)
    steps = cfg.eval_steps if kind == "random" else cfg.structured_steps
    t0 = time.perf_counter()
    results = []
    for seed in seeds:
        s, g = scenario(kind, n, cfg, seed)
        results.append(run_episode(controller, s.to(device), g.to(device), cfg, steps, cbf, policy))
    count = len(results)
    reach = sum(r.goal_reach for r in results) / count
    return {
        "scenario": kind,
        "N": n,
        "policy": controller,
        "episodes": count,
        "safety_ratio": sum(r.safe_sum for r in results) / sum(r.steps for r in results),
        "goal_reach": reach,
        "reward_dist": cfg.reward_scale * reach,
        "dist_error": sum(r.dist_error for r in results) / count,
        "seconds": time.perf_counter() - t0,
        "episode_safety": tuple(r.safe_sum / r.steps for r in results),
    }


def evaluate(
    cfg: EvalConfig, cbf: core.CBFNet | None, policy: core.PolicyNet | None
) -> list[dict[str, Any]]:
    """The table rows: one per (scenario, N, controller), on seeds ``seed, seed + 1, ...``."""
    jobs = [(k, n, c) for k in cfg.scenarios for n in cfg.agent_counts for c in cfg.policies]
    bar: Any = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="evaluate", dynamic_ncols=True)
    rows = []
    for kind, n, controller in jobs:
        seeds = range(cfg.seed, cfg.seed + episodes_for(n, cfg))
        rows.append(measure(kind, n, controller, seeds, cfg, cbf, policy))
        if bar is not None:
            bar.set_postfix(
                scenario=kind, N=n, policy=controller, safety=f"{rows[-1]['safety_ratio']:.4f}"
            )
            bar.update(1)
    if bar is not None:
        bar.close()
    return rows


# --------------------------------------------------------------------------- reports


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a GitHub markdown table."""
    return tables.markdown(rows, COLUMNS)


def write_tables(rows: list[dict[str, Any]], out_dir: Path) -> None:
    """``results.md`` and ``results.csv``, and the policy-against-LQR comparison beside them."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.md").write_text(markdown_table(rows))
    tables.write_csv(rows, COLUMNS, out_dir / "results.csv")
    comparison.write(comparison.policy_vs_lqr(rows), out_dir)


def plot_vs_n(rows: list[dict[str, Any]], path: Path) -> None:
    """Safety ratio and goal reach against N, one line per (scenario, controller)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    styles = {"random": "-", "circle": "--", "polygon": ":"}
    colours = {"lqr": "tab:red", "macbf": "tab:blue", "macbf+refine": "tab:green"}
    keys = sorted({(r["scenario"], r["policy"]) for r in rows})
    for ax, metric in zip(axes, ("safety_ratio", "goal_reach"), strict=True):
        for kind, controller in keys:
            pts = sorted(
                (r["N"], r[metric])
                for r in rows
                if r["scenario"] == kind and r["policy"] == controller
            )
            ax.plot(
                [p[0] for p in pts],
                [p[1] for p in pts],
                marker="o",
                linestyle=styles.get(kind, "-"),
                color=colours.get(controller),
                label=f"{controller} / {kind}",
            )
        ax.set_xscale("log", base=2)
        ax.set_xlabel("agents N")
        ax.set_ylabel(metric.replace("_", " "))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _kept(ep: Episode) -> tuple[np.ndarray, np.ndarray]:
    """Trajectory ``[T + 1, N, 4]`` and unsafe flags ``[T, N]`` of an episode run with keep."""
    if ep.trajectory is None or ep.unsafe is None:
        raise ValueError("the episode was run without keep=True: no trajectory to draw")
    return ep.trajectory.numpy(), ep.unsafe.numpy()


def plot_trajectories(episodes: dict[str, Episode], g: Tensor, title: str, path: Path) -> None:
    """Paths of each controller side by side; red dots where an agent was unsafe."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(episodes), figsize=(4.5 * len(episodes), 4.5), squeeze=False)
    for ax, (controller, ep) in zip(axes[0], episodes.items(), strict=True):
        traj, bad = _kept(ep)
        ax.plot(traj[:, :, 0], traj[:, :, 1], linewidth=0.7, alpha=0.8)
        ax.scatter(traj[0, :, 0], traj[0, :, 1], s=8, c="k", marker="o", label="start")
        ax.scatter(g[:, 0], g[:, 1], s=14, c="k", marker="x", label="goal")
        pos = traj[1:][bad]
        ax.scatter(pos[:, 0], pos[:, 1], s=10, c="red", label="unsafe")
        safety = ep.safe_sum / ep.steps
        ax.set_title(f"{controller}: safety {safety:.3f}, reach {ep.goal_reach:.2f}", fontsize=9)
        ax.set_aspect("equal")
    axes[0][0].legend(fontsize=7, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_gif(ep: Episode, g: Tensor, cfg: RolloutConfig, title: str, path: Path) -> None:
    """An animated GIF of one episode: agents as discs of diameter ``dist_min``, red if unsafe."""
    import imageio.v2 as imageio
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    traj, unsafe = _kept(ep)
    lo = min(traj[..., :2].min(), float(g.min())) - 0.3
    hi = max(traj[..., :2].max(), float(g.max())) + 0.3
    frames: list[Any] = []
    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=80)
    canvas = FigureCanvasAgg(fig)
    for t in range(traj.shape[0]):
        ax.clear()
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.set_aspect("equal")
        ax.scatter(g[:, 0], g[:, 1], s=12, c="0.6", marker="x")
        colours = ["tab:blue"] * traj.shape[1]
        if t > 0:
            colours = ["red" if u else "tab:blue" for u in unsafe[t - 1].tolist()]
        for i in range(traj.shape[1]):
            ax.add_patch(
                plt.Circle((traj[t, i, 0], traj[t, i, 1]), cfg.dist_min / 2, color=colours[i])
            )
        ax.set_title(f"{title}  t = {t * cfg.dt:.1f} s", fontsize=9)
        canvas.draw()
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    imageio.mimsave(path, frames, duration=cfg.dt, loop=0)


def write_figures(
    rows: list[dict[str, Any]],
    cfg: EvalConfig,
    cbf: core.CBFNet | None,
    policy: core.PolicyNet | None,
    out_dir: Path,
) -> None:
    """The plot against N, one trajectory PNG per scenario family and the GIF."""
    device = resolve_device(cfg.device)
    plot_vs_n(rows, out_dir / "safety_vs_n.png")
    n = cfg.gif_agents
    for kind in cfg.scenarios:
        steps = cfg.eval_steps if kind == "random" else cfg.structured_steps
        s, g = scenario(kind, n, cfg, cfg.seed)
        eps = {
            c: run_episode(c, s.to(device), g.to(device), cfg, steps, cbf, policy, keep=True)
            for c in cfg.policies
        }
        plot_trajectories(eps, g, f"{kind}, N = {n}", out_dir / f"trajectories_{kind}_{n}.png")
        if kind == cfg.gif_scenario:
            best = "macbf+refine" if "macbf+refine" in eps else next(iter(eps))
            write_gif(eps[best], g, cfg, f"{best}, {kind}", out_dir / f"{kind}_{n}_{best}.gif")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m macbf.evaluate", description=(__doc__ or "").split("\n")[0]
    )
    add_arguments(parser, EvalConfig)
    cfg = from_args(EvalConfig, parser.parse_args(argv))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    if cfg.device == "cpu":
        torch.set_num_threads(cfg.num_threads)
    device = resolve_device(cfg.device)
    learned = any(p != "lqr" for p in cfg.policies)
    cbf, policy = load_networks(cfg.checkpoint, cfg, device) if learned else (None, None)
    out_dir = Path(cfg.out_dir)
    t0 = time.perf_counter()
    rows = evaluate(cfg, cbf, policy)
    write_tables(rows, out_dir)
    (out_dir / "config.txt").write_text(f"{dataclasses.asdict(cfg)}\n{method_fields(cfg)}\n")
    log.info("table (%.1f s):\n%s", time.perf_counter() - t0, markdown_table(rows))
    log.info("%s", comparison.verdict(comparison.policy_vs_lqr(rows)))
    if cfg.figures:
        write_figures(rows, cfg, cbf, policy, out_dir)
    log.info("wrote %s", out_dir)


if __name__ == "__main__":
    main()
