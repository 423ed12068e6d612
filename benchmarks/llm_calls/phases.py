"""The phases of the run: bootstrap labels, refits, training with a paced budget, the baseline."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from benchmarks.llm_calls.tally import RecordingClient, Tally, window
from benchmarks.llm_calls.teacher import NoisyTeacher
from fakes import FakeAnthropic
from trainer.client import OracleClient

ROOT = Path(__file__).resolve().parents[2]
ADMIN_KEY = "bench-admin"


def bootstrap_rows(n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` dataset rows (unlabeled) of mixed heuristic/random driving in the training's
    traffic, spread over episodes."""
    import numpy as np

    from surrogate.dataset import DatasetConfig, simulate_chunk

    config = DatasetConfig(
        samples=n, seed=seed, policy="mixed", epsilon=0.5, vehicles_density=(1.0, 1.0),
        initial_spacing=(1.0, 1.0), ego_spacing=(2.0, 2.0), initial_lane=(0, 3), duration=40,
    )  # fmt: skip
    rows: list[dict[str, Any]] = []
    chunk = 0
    while len(rows) < 3 * n:
        rows += simulate_chunk(config, chunk)
        chunk += 1
    rng = np.random.default_rng(seed)
    picked = sorted(rng.choice(len(rows), n, replace=False).tolist())
    return [rows[i] for i in picked]


def label(client: OracleClient, bodies: list[dict[str, Any]]) -> list[dict[str, Any]]:
    job = client.label(bodies, backend="claude")
    while True:
        status = client.label_status(job["job_id"])
        if status["state"] != "running":
            break
        print(f"  bootstrap labels: {status['done']}/{status['total']}", file=sys.stderr)
        time.sleep(5.0)
    if status["state"] != "done":
        raise RuntimeError(f"bootstrap labeling ended {status['state']}: {status}")
    return client.label_results(job["job_id"])


def refit(data: Path, cache_dir: Path, out: Path, url: str, threshold: float, log: Path) -> float:
    """``python -m surrogate.refit`` → a new model swapped in; returns its wall time."""
    start = time.perf_counter()
    with log.open("a") as f:
        subprocess.run(
            [sys.executable, "-m", "surrogate.refit", "--data", str(data), "--distill",
             str(cache_dir), "--out", str(out), "--oracle-url", url, "--admin-key", ADMIN_KEY,
             "--min-confidence", str(threshold)],
            check=True, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT,
        )  # fmt: skip
    return time.perf_counter() - start


def train(
    url: str, out: Path, timesteps: int, seed: int, client: OracleClient, learning_starts: int
) -> float:
    from trainer.train import TrainConfig
    from trainer.train import train as run

    config = TrainConfig(
        shaping="oracle", timesteps=timesteps, seed=seed, out=out, oracle_url=url,
        oracle_timeout=30.0, learning_starts=learning_starts, progress_bar=False,
        checkpoint_every=10**9,
    )  # fmt: skip
    start = time.perf_counter()
    run(config, client=client)
    return time.perf_counter() - start


def run(
    args: argparse.Namespace,
    work: Path,
    url: str,
    cache_dir: Path,
    teacher: NoisyTeacher,
    fake: FakeAnthropic,
) -> dict[str, Any]:
    import pandas as pd

    from surrogate.dataset import COLUMNS

    admin = OracleClient(url, admin_key=ADMIN_KEY, timeout=60.0)
    start = time.perf_counter()
    print(f"bootstrap: {args.bootstrap} observations labeled by the LLM ...", file=sys.stderr)
    rows = bootstrap_rows(args.bootstrap, args.seed)
    bodies = [json.loads(r["observation"]) for r in rows]
    for body in bodies:
        teacher.register(body)
    labels = label(admin, bodies)
    for row, lab in zip(rows, sorted(labels, key=lambda r: r["index"]), strict=True):
        row.update(action=lab["action"], label=lab["label"], source=lab["source"], backend="claude")
    data = work / "bootstrap.parquet"
    pd.DataFrame(rows, columns=list(COLUMNS)).to_parquet(data, index=False)
    log = work / "refit.log"
    # The first fit: the bootstrap alone (the distillation log holds the same answers).
    refit_seconds = [refit(data, cache_dir, work / "model-0.skops", url, args.min_confidence, log)]
    bootstrap_calls = fake.calls
    bootstrap_seconds = time.perf_counter() - start
    print(f"bootstrap: {bootstrap_calls} LLM calls, {bootstrap_seconds:.0f} s", file=sys.stderr)

    windows = args.timesteps // args.refit_every
    per_window = (args.calls - args.bootstrap) / windows
    tally = Tally()
    client = RecordingClient(url, teacher=teacher, tally=tally, timeout=30.0)
    stop = threading.Event()

    def pacer() -> None:
        """Every ``--refit-every`` steps: a window's share of the budget and a refit."""
        done = 0
        last: dict[str, Any] = {"steps": 0, "calls": fake.calls, **dict(tally.sources)}
        admin.set_budget(limit_calls=round(args.bootstrap + per_window))
        while not stop.is_set() and done < windows - 1:
            time.sleep(0.5)
            if tally.steps < (done + 1) * args.refit_every:
                continue
            done += 1
            now = {"steps": tally.steps, "calls": fake.calls, **dict(tally.sources)}
            tally.windows.append(window(last, now))
            last = now
            admin.set_budget(limit_calls=round(args.bootstrap + per_window * (done + 1)))
            model = work / f"model-{done}.skops"
            refit_seconds.append(refit(data, cache_dir, model, url, args.min_confidence, log))
            print(
                f"  {tally.steps} steps, {fake.calls} LLM calls, refit {done} in "
                f"{refit_seconds[-1]:.0f} s; {dict(tally.sources)}",
                file=sys.stderr,
            )
        stop.wait()
        tally.windows.append(window(last, {"steps": tally.steps, "calls": fake.calls,
                                            **dict(tally.sources)}))  # fmt: skip

    thread = threading.Thread(target=pacer, daemon=True)
    thread.start()
    print(f"training {args.timesteps} steps on cache,surrogate,claude ...", file=sys.stderr)
    wall = train(url, work / "run-chain", args.timesteps, args.seed, client, 200)
    stop.set()
    thread.join(timeout=120)
    chain_calls = fake.calls
    budget = admin.budget()

    print(f"baseline: {args.baseline_steps} steps with one LLM call per step ...", file=sys.stderr)
    admin.set_backend(["claude"])
    admin.set_budget(limit_calls=None)
    base_tally = Tally()
    base_client = RecordingClient(url, teacher=teacher, tally=base_tally, timeout=30.0)
    before = fake.calls
    # Learning from step 32, so that nearly every measured step pays for its gradient step too.
    base_wall = train(url, work / "run-baseline", args.baseline_steps, args.seed, base_client, 32)
    base_calls = fake.calls - before
    base_rate = args.baseline_steps / base_wall
    return {
        "bootstrap_calls": bootstrap_calls,
        "bootstrap_seconds": bootstrap_seconds,
        "llm_calls": chain_calls,
        "llm_calls_in_training": chain_calls - bootstrap_calls,
        "budget": budget,
        "steps": tally.steps,
        "misses": tally.misses,
        "sources": dict(tally.sources),
        "not_asked": tally.not_asked,
        "agreement_llm": tally.agree_llm / max(tally.not_asked, 1),
        "agreement_heuristic": tally.agree_heuristic / max(tally.not_asked, 1),
        "agreement_llm_confident": tally.confident_agree_llm / max(tally.confident, 1),
        "llm_answers_matching_teacher": tally.llm_answers_matching / max(tally.llm_answers, 1),
        "windows": tally.windows,
        "refit_seconds": refit_seconds,
        "wall_seconds": wall,
        "baseline_steps": base_tally.steps,
        "baseline_calls": base_calls,
        "baseline_sources": dict(base_tally.sources),
        "baseline_rate": base_rate,
        "baseline_wall_extrapolated": args.timesteps / base_rate,
        "timesteps": args.timesteps,
        "noise_ceiling": 1.0 - args.noise,
    }
