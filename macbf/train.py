"""Train the MACBF barrier and policy networks: ``python -m macbf.train [--option value ...]``.

Each update draws a fresh random scenario, rolls the current policy out without a graph for up
to ``rollout_steps`` steps (stopping once the mean goal distance is below ``stop_dist``), then
computes the losses of all visited states in one batched pass and takes one Adam step, on the
CBF for ``alternate_every`` updates, then on the policy for as many, and so on. The network not
being updated is frozen during the pass, which skips gradients that would be thrown away.

Checkpoints (``run_dir/checkpoints/step_XXXXXX.pt`` every ``save_every`` updates, and
``latest.pt``) hold both networks, both optimisers, the scenario generator and the config;
``--resume auto`` continues from ``latest.pt``. ``--init-from PATH`` starts a run from another
run's checkpoint (the shipped ``macbf/checkpoints/macbf_32.pt``: update 15000) as if it were
that run going on, and resumes ``run_dir`` instead once it has a ``latest.pt``, so the same
command line both starts and continues a run. SIGINT and SIGTERM stop the run after the
current update and save ``latest.pt`` (a second SIGINT stops at once); a run killed outright
loses at most ``save_every`` updates. TensorBoard scalars go to ``run_dir/tb``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from common.cli import add_arguments, from_args
from common.files import replacing
from macbf import core
from macbf.config import TrainConfig, method_fields

log = logging.getLogger(__name__)


def resolve_device(name: str) -> torch.device:
    """``cpu`` or ``cuda``; asking for CUDA where there is none is an error, not a fallback."""
    if name not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda', got {name!r}")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' requested but torch.cuda.is_available() is False")
    return torch.device(name)


@torch.no_grad()
def rollout(policy: core.PolicyNet, s: Tensor, g: Tensor, cfg: TrainConfig) -> Tensor:
    """States at which the losses are taken: ``s_0 .. s_t`` (``[T, N, 4]``), no graph.

    The rollout stops after the step that brings the mean goal distance below ``stop_dist``;
    the state it reaches is not used, as in the original loop.
    """
    visited = []
    for _ in range(cfg.rollout_steps):
        visited.append(s)
        nb = core.neighbourhood(s, cfg.top_k)
        a = policy(core.relative_states(s, nb.idx), nb.is_self, s, g)
        s = core.euler_step(s, a, cfg.dt)
        if float(core.goal_distances(s, g).mean()) < cfg.stop_dist:
            break
    return torch.stack(visited)


def _set_trainable(module: nn.Module, flag: bool) -> None:
    for p in module.parameters():
        p.requires_grad_(flag)


class Trainer:
    """Networks, optimisers, scenario generator and step counter of one training run."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        torch.manual_seed(cfg.seed)
        cbf, policy = core.make_networks(cfg)
        self.cbf, self.policy = cbf.to(self.device), policy.to(self.device)
        self.opt_cbf = torch.optim.Adam(self.cbf.parameters(), lr=cfg.lr)
        self.opt_policy = torch.optim.Adam(self.policy.parameters(), lr=cfg.lr)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.step = 0

    # ----------------------------------------------------------------- one update
    def phase(self, step: int | None = None) -> str:
        """``"cbf"`` or ``"policy"``: which network update ``step`` trains."""
        step = self.step if step is None else step
        return "cbf" if (step // self.cfg.alternate_every) % 2 == 0 else "policy"

    def update(self) -> dict[str, float]:
        """One scenario, one rollout, one batched loss pass, one Adam step."""
        cfg = self.cfg
        s, g = core.random_scenario(cfg.num_agents, cfg, self.gen)
        s, g = s.to(self.device), g.to(self.device)
        states = rollout(self.policy, s, g, cfg)
        phase = self.phase()
        train_cbf = phase == "cbf"
        _set_trainable(self.cbf, train_cbf)
        _set_trainable(self.policy, not train_cbf)
        opt = self.opt_cbf if train_cbf else self.opt_policy
        opt.zero_grad(set_to_none=True)
        out = core.losses(self.cbf, self.policy, states, g, cfg)
        decay = core.weight_decay([self.cbf if train_cbf else self.policy], cfg.weight_decay)
        (out["total"] + decay).backward()
        opt.step()
        _set_trainable(self.cbf, True)
        _set_trainable(self.policy, True)
        self.step += 1
        stats = {k: float(v.detach()) for k, v in out.items()}
        stats["rollout_len"] = float(states.shape[0])
        stats["final_goal_dist"] = float(core.goal_distances(states[-1], g).mean())
        self._last_states = states
        return stats

    def rollout_safety(self) -> float:
        """Mean safety ratio (the evaluation metric) over the last rollout's states."""
        states = getattr(self, "_last_states", None)
        if states is None:
            return float("nan")
        return sum(core.safety_ratio(st, self.cfg) for st in states) / states.shape[0]

    # ----------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "cbf": self.cbf.state_dict(),
            "policy": self.policy.state_dict(),
            "opt_cbf": self.opt_cbf.state_dict(),
            "opt_policy": self.opt_policy.state_dict(),
            "generator": self.gen.get_state(),
            "config": dataclasses.asdict(self.cfg),
            "method": method_fields(self.cfg),
        }

    def save(self, path: Path) -> None:
        with replacing(path) as tmp:
            torch.save(self.state_dict(), tmp)

    def load(self, path: Path) -> None:
        """Continue from ``path``'s full state; the learning rate stays this config's."""
        ckpt = torch.load(path, map_location="cpu", weights_only=False)  # the generator: CPU
        stored = ckpt.get("method", {})
        for key, value in method_fields(self.cfg).items():
            if key in stored and stored[key] != value:
                log.warning("%s has %s=%s, continuing with %s", path, key, stored[key], value)
        self.cbf.load_state_dict(ckpt["cbf"])
        self.policy.load_state_dict(ckpt["policy"])
        self.opt_cbf.load_state_dict(ckpt["opt_cbf"])  # moves the moments to the device
        self.opt_policy.load_state_dict(ckpt["opt_policy"])
        for opt in (self.opt_cbf, self.opt_policy):  # the stored state carries its own lr
            for group in opt.param_groups:
                group["lr"] = self.cfg.lr
        self.gen.set_state(ckpt["generator"])
        self.step = int(ckpt["step"])


def start_path(cfg: TrainConfig) -> Path | None:
    """The checkpoint a run continues from: ``--resume`` (a path, or ``auto``: ``run_dir``'s
    ``latest.pt``), else ``run_dir``'s ``latest.pt`` when ``--init-from`` is set, else the
    ``--init-from`` checkpoint; ``None`` for a fresh start."""
    latest = Path(cfg.run_dir) / "checkpoints" / "latest.pt"
    if cfg.resume and cfg.resume != "auto":
        path = Path(cfg.resume)
        if not path.exists():
            raise FileNotFoundError(f"--resume {cfg.resume!r}: no such checkpoint")
        return path
    if (cfg.resume == "auto" or cfg.init_from) and latest.exists():
        return latest
    if cfg.init_from:
        path = Path(cfg.init_from)
        if not path.exists():
            raise FileNotFoundError(f"--init-from {cfg.init_from!r}: no such checkpoint")
        return path
    return None


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event that SIGINT or SIGTERM sets, so that the loop stops between two updates; a
    second SIGINT raises ``KeyboardInterrupt`` at once. Outside the main thread (where signal
    handlers cannot be set) the event is never set."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum: int, frame: object) -> None:
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        log.warning("%s: stopping after this update", signal.Signals(signum).name)
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def train(cfg: TrainConfig) -> tuple[Trainer, list[dict[str, float]]]:
    """Run (or continue) a training; returns the trainer and the per-update statistics.

    It returns early, at a saved update, after SIGINT or SIGTERM (:func:`stop_on_signals`)."""
    if cfg.device == "cpu":
        torch.set_num_threads(cfg.num_threads)
    trainer = Trainer(cfg)
    start_from = start_path(cfg)
    if start_from is not None:
        trainer.load(start_from)
        log.info("continuing from %s at update %d", start_from, trainer.step)
    first = trainer.step
    run_dir = Path(cfg.run_dir)
    ckpt_dir = run_dir / "checkpoints"
    from torch.utils.tensorboard import SummaryWriter  # heavy import, only when training

    writer = SummaryWriter(str(run_dir / "tb"))
    history: list[dict[str, float]] = []
    bar: Any = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.train_steps, initial=trainer.step, desc="macbf", dynamic_ncols=True)
    start = time.perf_counter()
    between_updates = True  # the state is that of a whole number of updates
    try:
        with stop_on_signals() as stop:
            while trainer.step < cfg.train_steps and not stop.is_set():
                between_updates = False
                stats = trainer.update()
                between_updates = True
                history.append(stats)
                step = trainer.step
                if step % cfg.log_every == 0:
                    stats["safety_ratio"] = trainer.rollout_safety()
                    for key, value in stats.items():
                        group = "loss" if key in (*core.LOSS_TERMS, "total") else "train"
                        writer.add_scalar(f"{group}/{key}", value, step)
                    rate = (step - first) / (time.perf_counter() - start)
                    writer.add_scalar("train/updates_per_s", rate, step)
                if bar is not None:
                    bar.update(1)
                    if step % cfg.log_every == 0:
                        bar.set_postfix(
                            loss=f"{stats['total']:.4f}",
                            safe=f"{stats['safety_ratio']:.3f}",
                            phase=trainer.phase(step - 1),
                        )
                if step % cfg.save_every == 0:
                    trainer.save(ckpt_dir / f"step_{step:06d}.pt")
                    trainer.save(ckpt_dir / "latest.pt")
    finally:  # an interrupted run keeps its progress, unless it stopped inside an update
        if between_updates and trainer.step > first:
            trainer.save(ckpt_dir / "latest.pt")
        writer.close()
        if bar is not None:
            bar.close()
    return trainer, history


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m macbf.train", description=(__doc__ or "").split("\n")[0]
    )
    add_arguments(parser, TrainConfig)
    cfg = from_args(TrainConfig, parser.parse_args(argv))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    log.info("config: %s", cfg)
    t0 = time.perf_counter()
    trainer, history = train(cfg)
    seconds = time.perf_counter() - t0
    log.info(
        "at update %d of %d after %d updates in %.1f s (%.2f updates/s with start-up)",
        trainer.step,
        cfg.train_steps,
        len(history),
        seconds,
        len(history) / seconds,
    )


if __name__ == "__main__":
    main()
