"""Env steps per second of DQN training: shaped vs unshaped, and ``--n-envs 2`` vs 1.

Each configuration is a real ``python -m trainer.train`` process (thesis defaults: MLP 256x256,
learning starts 200, one gradient step per vector step) on ``highway-fast-v0``; the rate is
``progress.json``'s, which counts from the start of learning (process start-up excluded). The
shaped runs ask a real oracle (``python -m oracle_service``, chain ``cache,heuristic``, started
here) through the prefetching ``/recommend/batch`` wrapper. Configurations alternate over
``--rounds`` rounds; each figure is the best round.

    .venv/bin/python -m benchmarks.training_throughput [--timesteps 3000] [--rounds 2]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks._util import free_port, save_result, wait_ready
from trainer.oracle_process import spawn

ROOT = Path(__file__).resolve().parent.parent

CONFIGS = {
    "unshaped, 1 env": ["--shaping", "none", "--n-envs", "1"],
    "shaped, 1 env": ["--shaping", "oracle", "--n-envs", "1"],
    "unshaped, 2 envs": ["--shaping", "none", "--n-envs", "2"],
    "shaped, 2 envs": ["--shaping", "oracle", "--n-envs", "2"],
    # SB3's own order (env in this process for one env, gradient step after the step): the
    # baseline of trainer.overlap's gain. "unshaped, 1 env" is that order too by default.
    "unshaped, 1 env, SB3 order": ["--shaping", "none", "--n-envs", "1", "--no-overlap"],
    "shaped, 1 env, SB3 order": ["--shaping", "oracle", "--n-envs", "1", "--no-overlap"],
    "unshaped, 2 envs, SB3 order": ["--shaping", "none", "--n-envs", "2", "--no-overlap"],
}


def run(name: str, extra: list[str], timesteps: int, url: str, work: Path) -> float:
    out = work / name.replace(" ", "").replace(",", "-")
    cmd = [
        sys.executable, "-m", "trainer.train", "--timesteps", str(timesteps), "--no-progress",
        "--oracle-url", url, "--out", str(out), "--checkpoint-every", str(10 * timesteps),
        *extra,
    ]  # fmt: skip
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    progress = json.loads((out / "progress.json").read_text())
    return float(progress["steps_per_s"])


def overhead(url: str, steps: int, seed: int = 0) -> dict[str, float]:
    """Env steps/s with one seeded random action sequence, unshaped vs shaped, no learning:
    the shaping's own cost, without the trajectory differences a learning agent brings."""
    import numpy as np
    from stable_baselines3.common.vec_env import DummyVecEnv

    from trainer.client import OracleClient
    from trainer.envs import make_env
    from trainer.wrappers import OracleRequestInfo, OracleShapedVecEnv

    actions = np.random.default_rng(seed).integers(0, 5, size=steps)
    rates = {}
    for name in ("unshaped", "shaped", "unshaped ", "shaped "):
        client = OracleClient(url)
        if name.strip() == "shaped":
            venv = OracleShapedVecEnv(DummyVecEnv([lambda: OracleRequestInfo(make_env())]), client)
        else:
            venv = DummyVecEnv([make_env])
        venv.seed(seed)
        venv.reset()
        gc.collect()
        gc.freeze()  # as trainer.train does before learning
        start = time.perf_counter()
        for a in actions:
            venv.step(np.array([a]))
        rates[name] = steps / (time.perf_counter() - start)
        venv.close()
        client.close()
    return {
        "unshaped": max(rates["unshaped"], rates["unshaped "]),
        "shaped": max(rates["shaped"], rates["shaped "]),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument(
        "--only", choices=["1", "2"], default=None, help="only the 1- or 2-env pair"
    )
    parser.add_argument(
        "--overhead",
        type=int,
        default=0,
        metavar="STEPS",
        help="instead: the same random actions with and without shaping, no learning",
    )
    args = parser.parse_args(argv)
    configs = {k: v for k, v in CONFIGS.items() if args.only is None or f"{args.only} env" in k}
    work = Path(tempfile.mkdtemp(prefix="bench-train-"))
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    oracle = spawn(port, work / "cache", subprocess.DEVNULL, "cache,heuristic")
    try:
        wait_ready(url)
        if args.overhead:
            figures = overhead(url, args.overhead)
            ratio = figures["shaped"] / figures["unshaped"]
            print(json.dumps({**figures, "ratio": round(ratio, 3)}, indent=2))
            print(f"\nshaping overhead alone: shaped / unshaped = {ratio:.3f} (same actions)")
            return 0
        rates: dict[str, list[float]] = {name: [] for name in configs}
        for r in range(args.rounds):
            for name, extra in configs.items():
                rate = run(name, extra, args.timesteps, url, work / f"round{r}")
                rates[name].append(rate)
                print(f"  round {r}: {name:<17} {rate:7.1f} steps/s", file=sys.stderr)
    finally:
        oracle.terminate()
        oracle.wait(timeout=10)
    best = {name: max(values) for name, values in rates.items()}

    def ratio(a: str, b: str) -> float | None:
        return round(best[a] / best[b], 3) if a in best and b in best else None

    report = {
        "date": time.strftime("%Y-%m-%d"),
        "cpus": os.cpu_count(),
        "timesteps": args.timesteps,
        "steps_per_s": best,
        "shaped_over_unshaped_1env": ratio("shaped, 1 env", "unshaped, 1 env"),
        "shaped_over_unshaped_2envs": ratio("shaped, 2 envs", "unshaped, 2 envs"),
        "two_envs_over_one_unshaped": ratio("unshaped, 2 envs", "unshaped, 1 env"),
        "two_envs_over_one_shaped": ratio("shaped, 2 envs", "shaped, 1 env"),
        "overlap_gain_1env": ratio("unshaped, 1 env", "unshaped, 1 env, SB3 order"),
        "overlap_gain_2envs": ratio("unshaped, 2 envs", "unshaped, 2 envs, SB3 order"),
        "sb3_order_shaped_over_unshaped_1env": ratio(
            "shaped, 1 env, SB3 order", "unshaped, 1 env, SB3 order"
        ),
        "sb3_order_two_envs_over_one": ratio(
            "unshaped, 2 envs, SB3 order", "unshaped, 1 env, SB3 order"
        ),
    }
    print(json.dumps(report, indent=2))
    print(
        f"\nshaped / unshaped: {report['shaped_over_unshaped_1env']} (1 env), "
        f"{report['shaped_over_unshaped_2envs']} (2 envs) — target >= 0.95;  "
        f"2 envs / 1: {report['two_envs_over_one_unshaped']} unshaped, "
        f"{report['two_envs_over_one_shaped']} shaped — target >= 1.6"
    )
    name = "training_throughput" + (f"-{args.only}env" if args.only else "")
    save_result(name, report, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
