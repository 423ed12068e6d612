"""Typed configuration of MACBF: method constants, training and evaluation options.

The defaults are those of the original "cars" experiment as issue 6 states them. Every field
can be overridden on the command line (``--field-name value``) through
:func:`common.cli.add_arguments` and :func:`common.cli.from_args`, which show
each field's comment as its ``--help``; tuple fields take several values
(``--agent-counts 8 32``) and booleans take ``--flag`` / ``--no-flag``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


@dataclass
class MethodConfig:
    """Constants of the method, shared by training, refinement and evaluation."""

    # --- dynamics and observation ---
    dt: float = 0.1  # [s] forward-Euler step of the double integrator
    top_k: int = 12  # neighbours each agent observes, itself included
    obs_radius: float = 1.0  # [m] neighbours farther than this are masked out
    dist_min: float = 0.07  # [m] r = DIST_MIN_THRES: closer than this is a collision
    time_to_collision: float = 2.0  # [s] constant-velocity horizon of the "dangerous" label
    alpha_cbf: float = 1.0  # [1/s] class-K gain in h(s') - h(s) + dt * alpha * h(s) >= 0
    gain_min: float = 0.2  # [1/s^2 or 1/s] policy gains are 2 * sigmoid(.) + gain_min
    gain_span: float = 2.0  # [-] scale of the sigmoid in the gains
    # --- scenarios ---
    goal_spread: float = 0.5  # [m] goal = start + U(-goal_spread, goal_spread)^2
    agents_per_area: float = 8.0  # [1/m^2] side L = sqrt(max(1, N / agents_per_area))
    # --- losses ---
    eps_dang: float = 1e-3  # [-] margin in max(h + eps, 0) and max(-d + eps, 0) on dangerous pairs
    eps_safe: float = 0.0  # [-] margin on safe pairs
    w_dang: float = 2.0  # [-] weight of the barrier loss on dangerous pairs
    w_safe: float = 1.0  # [-] weight of the barrier loss on safe pairs
    w_dang_deriv: float = 2.0  # [-] weight of the derivative loss on dangerous pairs
    w_safe_deriv: float = 1.0  # [-] weight of the derivative loss on safe pairs
    w_action: float = 0.01  # [-] weight of |‖a‖² − ‖a_ref‖²|
    loss_scale: float = 10.0  # [-] the weighted sum is multiplied by this
    weight_decay: float = 1e-8  # [-] coefficient of sum(w²)/2 over all weights
    # --- test-time refinement ---
    refine_steps: int = 50  # gradient steps on the action residual
    refine_lr: float = 0.3  # [m/s^2 per unit violation] step size of the refinement
    # --- metrics (the original evaluate.py) ---
    check_dist: float = 0.07  # [m] a pair closer than this counts as unsafe
    check_ttc: float = 0.1  # [s] ... or one within this time of a collision
    goal_tol: float = 0.2  # [m] an agent this close to its goal at the end has reached it
    reward_scale: float = 10.0  # [-] "reward distance" = reward_scale * share reaching goal


@dataclass
class TrainConfig(MethodConfig):
    """Options of ``python -m macbf.train``."""

    num_agents: int = 32  # agents per training scenario
    train_steps: int = 70000  # parameter updates (one fresh scenario each)
    rollout_steps: int = 50  # maximum steps of the policy rollout per scenario
    stop_dist: float = 0.07  # [m] rollout stops once the mean goal distance is below this
    lr: float = 1e-4  # Adam learning rate of both networks
    alternate_every: int = 10  # updates of the CBF, then as many of the policy, and so on
    save_every: int = 1000  # [updates] checkpoint period
    log_every: int = 10  # [updates] TensorBoard period
    seed: int = 0  # seeds scenarios and initial weights
    device: str = "cpu"  # "cpu" or "cuda"
    num_threads: int = 1  # torch intra-op threads on CPU (small tensors: 1 is fastest)
    run_dir: str = "runs/macbf"  # checkpoints and TensorBoard events go here
    resume: str = ""  # checkpoint to continue from ("" = start fresh, "auto" = newest in run_dir)
    init_from: str = ""  # start from this checkpoint's full state unless run_dir has one to resume
    progress: bool = True  # show a tqdm progress bar


@dataclass
class RolloutConfig(MethodConfig):
    """How a test episode runs: shared by ``python -m macbf.evaluate`` and ``macbf select``."""

    eval_steps: int = 50  # steps per random episode
    structured_steps: int = 80  # steps per circle / polygon episode (longer paths)
    eval_stop_dist: float = 0.07 / 3  # [m] episode ends early below this mean goal distance
    spawn_factor: float = 1.5  # [-] random scenarios spawn agents > spawn_factor * dist_min apart
    structured_spacing: float = 0.25  # [m] spacing of agents along the circle / polygon
    polygon_sides: int = 6  # sides of the polygon scenario
    device: str = "cpu"  # "cpu" or "cuda"
    num_threads: int = 2  # torch intra-op threads on CPU
    progress: bool = True  # show a tqdm progress bar


@dataclass
class EvalConfig(RolloutConfig):
    """Options of ``python -m macbf.evaluate``."""

    checkpoint: str = "macbf/checkpoints/macbf_32.pt"  # weights to evaluate
    agent_counts: tuple[int, ...] = (8, 32, 128, 512, 1024)  # N values of the table
    scenarios: tuple[str, ...] = ("random", "circle", "polygon")  # scenario families
    policies: tuple[str, ...] = ("lqr", "macbf", "macbf+refine")  # controllers compared
    episodes: int = 5  # episodes per (scenario, N) at most ...
    agent_budget: int = 2048  # ... and at most this many agents in all per (scenario, N)
    seed: int = 1000  # first scenario seed (episode e uses seed + e)
    out_dir: str = "runs/macbf_eval"  # table, plots, trajectories and GIF go here
    figures: bool = True  # write plots, trajectory PNGs and the GIF
    gif_scenario: str = "circle"  # scenario of the animated GIF
    gif_agents: int = 32  # N of the animated GIF


@dataclass
class SelectConfig(RolloutConfig):
    """Options of ``python -m macbf select``: choose a checkpoint on validation seeds.

    The metric: among the candidates whose refined controller (``macbf+refine``) reaches
    ``goal_reach >= min_goal_reach`` at ``agents`` agents on random scenarios of the validation
    seeds, the one with the highest refined safety ratio; ties go to fewer updates.
    """

    run_dir: str = "runs/macbf_long"  # training run: its checkpoints/step_*.pt are candidates
    extra_checkpoints: tuple[str, ...] = ("macbf/checkpoints/macbf_32.pt",)  # also candidates
    step_every: int = 1000  # [updates] only run checkpoints at multiples of this are candidates
    validation_seeds: tuple[int, ...] = (100, 101)  # random-scenario seeds, one episode each
    test_seeds_from: int = 1000  # the report's seeds (evaluate --seed) start here: kept out
    agents: int = 1024  # N of the selection metric
    min_goal_reach: float = 0.95  # [-] refined goal reach a candidate needs to qualify
    out_dir: str = "runs/macbf_select"  # selection.csv, selection.md and choice.json go here
    reuse: bool = True  # keep rows of selection.csv measured with the same settings


def method_fields(cfg: MethodConfig) -> dict[str, Any]:
    """The method constants of any config, as a plain dict (stored in checkpoints)."""
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(MethodConfig)}


__all__ = [
    "EvalConfig",
    "MethodConfig",
    "RolloutConfig",
    "SelectConfig",
    "TrainConfig",
    "method_fields",
]
