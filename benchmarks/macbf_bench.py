"""MACBF figures: evaluation time at 1024 agents x 50 steps, training throughput, the table.

* **eval time**: one random scenario with ``--agents`` agents (default 1024), 50 steps of each
  controller, with the per-step safety metric over all pairs, as ``python -m macbf.evaluate``
  runs it (the best of ``--rounds``);
* **training throughput**: updates per second of ``macbf.train`` at 32 agents (rollout of up
  to 50 steps plus one batched loss pass and one Adam step each), continued from the
  checkpoint's weights and optimiser state;
* **table**: the random-scenario rows of the evaluation for ``--agent-counts``.

    .venv/bin/python -m benchmarks.macbf_bench [--checkpoint macbf/checkpoints/macbf_32.pt]
        [--threads 1] [--agent-counts 32 1024] [--rounds 2] [--train-updates 40]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import torch

from benchmarks._util import save_result
from macbf import core, evaluate, train
from macbf.config import EvalConfig, TrainConfig


def eval_time(
    cfg: EvalConfig, cbf: core.CBFNet, policy: core.PolicyNet, n: int, rounds: int
) -> dict[str, tuple[float, float]]:
    """Best wall time (s) and safety ratio of 50 steps for each controller at ``n`` agents."""
    s, g = evaluate.scenario("random", n, cfg, cfg.seed)
    out = {}
    for controller in cfg.policies:
        best, safety = float("inf"), 0.0
        for _ in range(rounds):
            t0 = time.perf_counter()
            ep = evaluate.run_episode(controller, s, g, cfg, 50, cbf, policy)
            best = min(best, time.perf_counter() - t0)
            safety = ep.safe_sum / ep.steps
        out[controller] = (best, safety)
    return out


def train_throughput(updates: int, threads: int, checkpoint: str) -> tuple[float, float]:
    """Updates per second and mean rollout length of a 32-agent training continued from
    ``checkpoint`` (steady state: fresh weights often stop rollouts early), after two warm-up
    updates."""
    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(progress=False, run_dir=tmp, num_threads=threads)
        trainer = train.Trainer(cfg)
        trainer.load(Path(checkpoint))
        for _ in range(2):
            trainer.update()
        lengths = []
        t0 = time.perf_counter()
        for _ in range(updates):
            lengths.append(trainer.update()["rollout_len"])
        return updates / (time.perf_counter() - t0), sum(lengths) / len(lengths)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0] if __doc__ else None)
    parser.add_argument("--checkpoint", default=EvalConfig.checkpoint)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--agents", type=int, default=1024, help="N of the timing")
    parser.add_argument("--agent-counts", type=int, nargs="+", default=[32, 1024])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--train-updates", type=int, default=40)
    parser.add_argument("--no-table", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = EvalConfig(checkpoint=args.checkpoint, progress=False, figures=False)
    cbf, policy = evaluate.load_networks(cfg.checkpoint, cfg)
    print(
        f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.threads} thread(s), {time.strftime('%Y-%m-%d %H:%M')}"
    )
    print(f"\n## evaluation time, random scenario, {args.agents} agents x 50 steps\n")
    print("| controller | seconds | safety ratio |\n|---|---|---|")
    timing = eval_time(cfg, cbf, policy, args.agents, args.rounds)
    for controller, (sec, safety) in timing.items():
        print(f"| {controller} | {sec:.1f} | {safety:.4f} |")
    report: dict[str, object] = {
        "agents": args.agents,
        "steps": 50,
        "threads": args.threads,
        "eval": {c: {"seconds": sec, "safety": safety} for c, (sec, safety) in timing.items()},
    }
    rate, length = train_throughput(args.train_updates, args.threads, args.checkpoint)
    print(
        f"\n## training throughput, 32 agents, continued from the checkpoint: {rate:.1f} "
        f"updates/s, mean rollout {length:.0f} steps "
        f"({1000 / rate:.0f} ms/update; 70000 updates = {70000 / rate / 3600:.1f} h)"
    )
    report["train_updates_per_s"] = rate
    if not args.no_table:
        table_cfg = EvalConfig(
            checkpoint=args.checkpoint,
            agent_counts=tuple(args.agent_counts),
            scenarios=("random",),
            progress=False,
            figures=False,
        )
        t0 = time.perf_counter()
        rows = evaluate.evaluate(table_cfg, cbf, policy)
        print(f"\n## random scenarios ({time.perf_counter() - t0:.0f} s)\n")
        print(evaluate.markdown_table(rows))
        Path(tempfile.gettempdir(), "macbf_bench_table.md").write_text(
            evaluate.markdown_table(rows)
        )
        report["table"] = evaluate.markdown_table(rows)
    save_result("macbf_bench", report)


if __name__ == "__main__":
    main()
