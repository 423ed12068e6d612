"""Env steps per second of DQN training: shaped vs unshaped, and ``--n-envs 2`` vs 1.

Each configuration is a real ``python -m trainer.train`` process (thesis defaults: MLP 256x256,
learning starts 200, one gradient step per vector step) on ``highway-fast-v0``; the rate is
``progress.json``'s, which counts from the start of learning (process start-up excluded). The
shaped runs ask a real oracle (``python -m oracle_service``, chain ``cache,heuristic``, started
here) through the prefetching ``/recommend/batch`` wrapper.

The box's speed drifts over minutes (BENCHMARKS.md shows by how much), and a learning agent's
trajectory (and so the env's cost per step) depends on its seed and its rewards. So the
configurations are compared in *paired rounds*, seed ``r`` for both sides of a pair in round
``r``. By default each pair of :data:`PAIRS` runs *interleaved* (:func:`interleaved`: both
trainings started together, one stopped while the other runs, so both see the same minutes of
the machine), with an A/A pair (one configuration against itself) for the noise floor;
``--sequential`` runs every configuration once per round instead, back to back, in an order that
reverses every round. Each ratio is computed inside each round, and the headline figure is the
median of the per-round ratios (with their range).

    .venv/bin/python -m benchmarks.training_throughput [--timesteps 1500] [--rounds 6] [--only 1]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks._util import free_port, publish, wait_ready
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


#: Each reported ratio: (key, numerator configuration, denominator configuration).
RATIOS = (
    ("shaped_over_unshaped_1env", "shaped, 1 env", "unshaped, 1 env"),
    ("shaped_over_unshaped_2envs", "shaped, 2 envs", "unshaped, 2 envs"),
    ("two_envs_over_one_unshaped", "unshaped, 2 envs", "unshaped, 1 env"),
    ("two_envs_over_one_shaped", "shaped, 2 envs", "shaped, 1 env"),
    ("overlap_gain_1env", "unshaped, 1 env", "unshaped, 1 env, SB3 order"),
    ("overlap_gain_2envs", "unshaped, 2 envs", "unshaped, 2 envs, SB3 order"),
    ("sb3_order_shaped_over_unshaped_1env",
     "shaped, 1 env, SB3 order", "unshaped, 1 env, SB3 order"),
    ("sb3_order_two_envs_over_one", "unshaped, 2 envs, SB3 order", "unshaped, 1 env, SB3 order"),
)  # fmt: skip


#: The pairs the default (interleaved) mode runs: (ratio key, numerator, denominator). The A/A
#: pair runs one configuration against itself under another name: its spread is the noise floor.
PAIRS = (
    *(r for r in RATIOS if r[0] in ("shaped_over_unshaped_1env", "two_envs_over_one_unshaped",
                                    "shaped_over_unshaped_2envs")),
    ("a_a_unshaped_1env", "unshaped, 1 env, SB3 order", "unshaped, 1 env"),
)  # fmt: skip


def _command(extra: list[str], timesteps: int, url: str, out: Path, seed: int) -> list[str]:
    return [
        sys.executable, "-m", "trainer.train", "--timesteps", str(timesteps), "--no-progress",
        "--seed", str(seed), "--oracle-url", url, "--out", str(out),
        "--checkpoint-every", str(10 * timesteps), "--progress-every", "0.2", *extra,
    ]  # fmt: skip


def _slug(name: str) -> str:
    return name.replace(" ", "").replace(",", "-")


def _steps(out: Path) -> tuple[int, bool] | None:
    try:
        progress = json.loads((out / "progress.json").read_text())
    except (OSError, ValueError):
        return None
    return int(progress["timesteps"]), bool(progress["done"])


def interleaved(
    commands: dict[str, list[str]],
    outs: dict[str, Path],
    slice_s: float = 2.0,
    min_steps: int = 200,
) -> dict[str, float]:
    """Two commands (``trainer.train`` runs writing ``progress.json`` into ``outs[name]``) at
    once, but never running together: this SIGSTOPs one process group and SIGCONTs the other
    every ``slice_s`` seconds, the first command first, so both see the same machine (its drift
    over minutes hits them alike). Each rate is steps over that run's own running time, from its
    first progress sample past ``min_steps`` (the learning start) to its last one before the end
    (progress is rewritten every 0.2 s of running, so either end is stale by at most that)."""
    pair = tuple(commands)
    if len(pair) != 2:
        raise ValueError(f"interleaved runs two commands, got {len(pair)}")
    # stderr to files: a pipe nobody reads before the end could fill and block a trainer.
    logs = {name: tempfile.TemporaryFile() for name in pair}
    procs = {
        name: subprocess.Popen(
            commands[name],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=logs[name],
            start_new_session=True,
        )
        for name in pair
    }
    os.killpg(procs[pair[1]].pid, signal.SIGSTOP)
    running_time = dict.fromkeys(pair, 0.0)
    samples: dict[str, list[tuple[float, int]]] = {name: [] for name in pair}
    try:
        turn = 0
        while any(p.poll() is None for p in procs.values()):
            name = pair[turn % 2]
            turn += 1
            proc = procs[name]
            if proc.poll() is not None:
                continue
            os.killpg(proc.pid, signal.SIGCONT)
            start = time.perf_counter()
            try:
                proc.wait(timeout=slice_s)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGSTOP)
            running_time[name] += time.perf_counter() - start
            seen = _steps(outs[name])
            if seen is not None and not seen[1] and seen[0] > min_steps:
                samples[name].append((running_time[name], seen[0]))
    finally:  # a stopped group would wait for ever: wake it, then end it, workers included
        for proc in procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGCONT)
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(timeout=30)
    errors = {}
    for name, proc in procs.items():
        if proc.returncode != 0:
            logs[name].seek(0)
            errors[name] = (
                f"{name} exited with {proc.returncode}:\n"
                + logs[name].read().decode(errors="replace")[-2000:]
            )
        logs[name].close()
    if errors:
        raise RuntimeError("\n".join(errors.values()))
    rates = {}
    for name in pair:
        points = samples[name]
        if len(points) < 2 or points[-1][0] - points[0][0] < 5 * slice_s:
            raise RuntimeError(f"{name}: too few progress samples ({points}); raise --timesteps")
        (t0, s0), (t1, s1) = points[0], points[-1]
        rates[name] = round((s1 - s0) / (t1 - t0), 2)
    return rates


def run(name: str, extra: list[str], timesteps: int, url: str, work: Path, seed: int) -> float:
    out = work / _slug(name)
    cmd = _command(extra, timesteps, url, out, seed)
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


def paired_ratios(rates: dict[str, list[float]]) -> dict[str, Any]:
    """For each of :data:`RATIOS` whose configurations ran: the median of the per-round ratios
    (``key``), every round's (``key_by_round``) and the ratio of the best rounds (``key_best``);
    ``None`` where a configuration did not run."""
    out: dict[str, Any] = {}
    for key, top, bottom in RATIOS:
        if top not in rates or bottom not in rates:
            out[key] = None
            continue
        by_round = [a / b for a, b in zip(rates[top], rates[bottom], strict=True)]
        out[key] = round(statistics.median(by_round), 3)
        out[f"{key}_by_round"] = [round(x, 3) for x in by_round]
        out[f"{key}_best"] = round(max(rates[top]) / max(rates[bottom]), 3)
    return out


def sequential(
    configs: dict[str, list[str]], args: argparse.Namespace, url: str, work: Path
) -> dict[str, Any]:
    """Every configuration once per round, one after the other (order reversed every round)."""
    rates: dict[str, list[float]] = {name: [] for name in configs}
    for r in range(args.rounds):
        order = list(configs) if r % 2 == 0 else list(reversed(configs))
        for name in order:
            rate = run(name, configs[name], args.timesteps, url, work / f"round{r}", seed=r)
            rates[name].append(rate)
            print(f"  round {r} (seed {r}): {name:<28} {rate:7.1f} steps/s", file=sys.stderr)
    return {
        "steps_per_s_by_round": rates,
        "steps_per_s": {name: statistics.median(values) for name, values in rates.items()},
        "steps_per_s_best": {name: max(values) for name, values in rates.items()},
        **paired_ratios(rates),
    }


def interleaved_rounds(args: argparse.Namespace, url: str, work: Path) -> dict[str, Any]:
    """Every pair of :data:`PAIRS` once per round (seed = round), each run :func:`interleaved`;
    which side starts alternates between rounds."""
    pairs = [p for p in PAIRS if args.only is None or f"{args.only} env" in p[1]]
    by_round: dict[str, list[float]] = {key: [] for key, _, _ in pairs}
    rates: dict[str, list[float]] = {}
    for r in range(args.rounds):
        for key, top, bottom in pairs:
            order = (top, bottom) if r % 2 == 0 else (bottom, top)
            outs = {name: work / f"round{r}" / _slug(name) for name in order}
            commands = {
                name: _command(CONFIGS[name], args.timesteps, url, outs[name], seed=r)
                for name in order
            }
            got = interleaved(commands, outs)
            by_round[key].append(round(got[top] / got[bottom], 3))
            for name, rate in got.items():
                rates.setdefault(f"{name} [{key}]", []).append(rate)
            print(
                f"  round {r} (seed {r}): {top} {got[top]:.1f} / {bottom} {got[bottom]:.1f}"
                f" steps/s = {by_round[key][-1]:.3f}",
                file=sys.stderr,
            )
    out: dict[str, Any] = {
        "steps_per_s_by_round": rates,
        "steps_per_s": {
            name: statistics.median(rates[f"{name} [{key}]"])
            for key, top, bottom in pairs
            for name in (top, bottom)
            if key != "a_a_unshaped_1env"
        },
    }
    for key, values in by_round.items():
        out[key] = round(statistics.median(values), 3)
        out[f"{key}_by_round"] = values
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=1500, help="per run")
    parser.add_argument(
        "--rounds", type=int, default=6, help="paired rounds (round r: every config, seed r)"
    )
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument(
        "--only", choices=["1", "2"], default=None, help="only the 1- or 2-env pair"
    )
    parser.add_argument(
        "--sequential",
        action="store_true",
        help="run every configuration alone, one after the other (default: pairs interleaved)",
    )
    parser.add_argument(
        "--overhead",
        type=int,
        default=0,
        metavar="STEPS",
        help="instead: the same random actions with and without shaping, no learning",
    )
    args = parser.parse_args(argv)
    # SIGTERM ends the run through the finally clauses (no trainer is left stopped).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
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
        if args.sequential:
            report = sequential(configs, args, url, work)
        else:
            report = interleaved_rounds(args, url, work)
    finally:
        oracle.terminate()
        oracle.wait(timeout=10)
    report = {
        "date": time.strftime("%Y-%m-%d"),
        "cpus": os.cpu_count(),
        "timesteps": args.timesteps,
        "rounds": args.rounds,
        "mode": "sequential" if args.sequential else "interleaved",
        **report,
    }
    headline = (
        f"medians of {args.rounds} paired rounds ({report['mode']}): "
        f"shaped / unshaped: {report.get('shaped_over_unshaped_1env')} (1 env), "
        f"{report.get('shaped_over_unshaped_2envs')} (2 envs) — target >= 0.95;  "
        f"2 envs / 1: {report.get('two_envs_over_one_unshaped')} unshaped — target >= 1.6;  "
        f"A/A (one config against itself): {report.get('a_a_unshaped_1env')}"
    )
    name = "training_throughput" + (f"-{args.only}env" if args.only else "")
    publish(name, report, headline, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
