"""``make demo``: a running oracle drives one real highway-env episode.

1. starts ``python -m oracle_service`` on a free loopback port (heuristic chain, cache under
   ``demo-output/cache``) and waits for ``/ready``;
2. drives one seeded ``highway-v0`` episode, asking ``POST /recommend`` at every decision and
   taking the recommended action, printing a step table;
3. replays the same seed: identical observations are now answered from the cache;
4. the surrogate: labels a small dataset through ``/label`` (``python -m surrogate.dataset``),
   fits the thesis's pipeline on raw and on scene features (``python -m surrogate.fit``) and
   swaps the model into the running oracle (chain ``cache,surrogate,heuristic``);
5. trains two small DQNs side by side, unshaped and shaped (the shaped one asking the chain
   above, so the surrogate answers most of its requests), and evaluates rl, llm and rl+llm;
6. prints the service's ``/metrics`` summary and what it wrote where.

The surrogate and the trainers are run as their own commands, the way a user runs them; the
demo only passes them the oracle's URL.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import re
import secrets
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import highway_env  # noqa: F401  (registers the envs)

from common.processes import free_port, stop
from trainer.client import OracleClient
from trainer.demo_episode import DEMO_CONFIG, FRAME_EVERY, drive, save_strip
from trainer.errors import DemoStepFailed
from trainer.oracle_process import STARTUP_TIMEOUT, spawn

ADMIN_KEY = secrets.token_hex(16)  # this demo's own oracle, for the surrogate swap


def start_oracle(port: int, cache_dir: Path, log_path: Path) -> subprocess.Popen[bytes]:
    return spawn(port, cache_dir, log_path.open("wb"), ORACLE_ADMIN_KEY=ADMIN_KEY)


def train_and_evaluate(url: str, out: Path, args: argparse.Namespace) -> list[tuple[Path, str]]:
    """Short unshaped and shaped trainings side by side, then the evaluation of rl, llm, rl+llm."""
    runs = out / "runs"
    if runs.exists():
        shutil.rmtree(runs)
    common = [
        "--timesteps", str(args.train_steps), "--duration", "20", "--net-arch", "64,64",
        "--learning-starts", "100", "--checkpoint-every", str(args.train_steps),
        "--oracle-url", url, "--no-progress", "--seed", "0",
    ]  # fmt: skip
    print(
        f"\ntraining two small DQNs side by side ({args.train_steps} steps each, "
        "highway-fast-v0): on the env reward alone, and shaped 0.7 r_env + 0.3 [a == a_oracle] ..."
    )
    started = time.perf_counter()
    procs = {}
    for name, shaping in (("rl-s0", "none"), ("shaped-s0", "oracle")):
        (runs / name).mkdir(parents=True, exist_ok=True)
        log = (runs / name / "train.log").open("wb")
        cmd = [
            sys.executable,
            "-m",
            "trainer.train",
            "--shaping",
            shaping,
            "--out",
            str(runs / name),
        ]
        procs[name] = subprocess.Popen(cmd + common, stdout=log, stderr=subprocess.STDOUT)
    for name, proc in procs.items():
        if proc.wait() != 0:
            log_path = runs / name / "train.log"
            print(log_path.read_text()[-2000:], file=sys.stderr)
            raise DemoStepFailed(f"training {name} failed; its log is {log_path}")
    print(f"  trained in {time.perf_counter() - started:.0f} s")
    evaluation = out / "eval"
    print(
        f"\nevaluating rl, llm (the oracle driving) and rl+llm on {args.eval_episodes} "
        "seeded episodes ..."
    )
    cmd = [
        sys.executable, "-m", "trainer.evaluate", "--env", "highway",
        "--rl", str(runs / "rl-s0"), "--rl-llm", str(runs / "shaped-s0"), "--oracle-url", url,
        "--episodes", str(args.eval_episodes), "--videos", "1", "--out", str(evaluation),
    ]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        print(result.stdout[-2000:], result.stderr[-2000:], file=sys.stderr)
        raise DemoStepFailed("the evaluation failed")
    print(result.stdout.strip())
    return [
        (runs, "the two training runs (model.zip, monitor/, tb/, config.json)"),
        (evaluation / "results.md", "the evaluation table with its figures and videos"),
        (evaluation, "results.csv, learning_curves.png, bars_*.png, videos/*.mp4"),
    ]


def surrogate_stage(url: str, out: Path, args: argparse.Namespace) -> list[tuple[Path, str]]:
    """Label a small dataset through the oracle, fit, and swap the model into the chain."""
    folder = out / "surrogate"
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    data, model, report = folder / "labels.parquet", folder / "model.skops", folder / "report"
    print(
        f"\nthe surrogate: labeling {args.surrogate_samples} observations of random-knob highway "
        "episodes through POST /label ..."
    )
    started = time.perf_counter()
    _run(
        [sys.executable, "-m", "surrogate.dataset", "--samples", str(args.surrogate_samples),
         "--oracle-url", url, "--out", str(data), "--duration", "30", "--chunk-episodes", "4",
         "--quiet"],
        "labeling the dataset",
    )  # fmt: skip
    print(f"  labeled in {time.perf_counter() - started:.0f} s; fitting the thesis's pipeline on")
    print("  raw features and XGBoost on scene features ...")
    started = time.perf_counter()
    fitted = _run(
        [sys.executable, "-m", "surrogate.fit", "--data", str(data), "--features", "both",
         "--model", "xgb", "--preprocessing", "raw:thesis,scene:scene", "--tsne-rows", "600",
         "--report", str(report), "--out", str(model)],
        "fitting the surrogate",
    )  # fmt: skip
    for line in fitted.stderr.splitlines():
        if "macro-F1" in line and "fits:" not in line:
            print("   ", line.strip())
    print(f"  fitted in {time.perf_counter() - started:.0f} s")
    # the fit's recommendation, written beside its report (surrogate.fit's recommendation.json)
    recommended = json.loads((report / "recommendation.json").read_text())["threshold"]
    threshold = recommended if recommended is not None else 0.9
    with OracleClient(url, admin_key=ADMIN_KEY, timeout=30.0) as client:
        state = client.set_backend(
            ["cache", "surrogate", "heuristic"],
            surrogate_min_confidence=threshold,
            surrogate_path=str(model.resolve()),
        )
    print(
        f"  swapped in: chain {','.join(state['chain'])}, surrogate_min_confidence {threshold}"
        f"\n  {state['links']['surrogate']['detail']}"
    )
    return [
        (data, "the labeled dataset (Parquet: observation, knobs, episode, label)"),
        (report / "report.md", "the surrogate report: raw vs scene, confusion matrices, t-SNE"),
        (model, "the served surrogate model (skops, with its metadata)"),
    ]


def _run(cmd: list[str], what: str) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        print(result.stdout[-2000:], result.stderr[-3000:], file=sys.stderr)
        raise DemoStepFailed(f"{what} failed: {' '.join(cmd)}")
    return result


def metrics_summary(text: str) -> dict[str, Any]:
    answers: dict[str, float] = {}
    summary: dict[str, Any] = {"answers_by_source": answers}
    for line in text.splitlines():
        m = re.match(r'oracle_answers_total\{fallback="(\w+)",source="(\w+)"\} (\S+)', line)
        if m:
            answers[m.group(2)] = answers.get(m.group(2), 0) + float(m.group(3))
        m = re.match(r"oracle_cache_hit_ratio (\S+)", line)
        if m:
            summary["cache_hit_ratio"] = float(m.group(1))
        m = re.match(r'oracle_answer_latency_seconds_(sum|count)\{source="(\w+)"\} (\S+)', line)
        if m:
            summary.setdefault("latency", {}).setdefault(m.group(2), {})[m.group(1)] = float(
                m.group(3)
            )
    summary["mean_latency_ms"] = {
        source: 1000 * v["sum"] / v["count"]
        for source, v in summary.pop("latency", {}).items()
        if v.get("count")
    }
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trainer.demo", description=__doc__)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument(
        "--steps", type=int, default=int(DEMO_CONFIG["duration"]), help="decisions to drive"
    )
    parser.add_argument("--out", type=Path, default=Path("demo-output"))
    parser.add_argument(
        "--keep-cache", action="store_true", help="keep the answer cache of an earlier demo run"
    )
    parser.add_argument(
        "--train-steps", type=int, default=1500, help="steps of each demo training (0: none)"
    )
    parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per policy")
    parser.add_argument(
        "--surrogate-samples",
        type=int,
        default=1500,
        help="observations to label for the surrogate (0: no surrogate stage)",
    )
    args = parser.parse_args(argv)
    try:
        return run_demo(args)
    except DemoStepFailed as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


def run_demo(args: argparse.Namespace) -> int:
    """The demo's stages for parsed ``args``; raises :class:`DemoStepFailed` when one fails."""
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    cache_dir = out / "cache"
    if cache_dir.exists() and not args.keep_cache:
        shutil.rmtree(cache_dir)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    print(f"starting the oracle on {url} (chain cache,heuristic; cache in {cache_dir}) ...")
    started = time.perf_counter()
    proc = start_oracle(port, cache_dir, out / "oracle.log")
    try:
        with OracleClient(url, timeout=10.0) as client:
            try:
                client.wait_ready(STARTUP_TIMEOUT, proc)
            except Exception:
                print((out / "oracle.log").read_text()[-3000:], file=sys.stderr)
                raise
            print(f"oracle ready in {time.perf_counter() - started:.2f} s\n")
            print(f"episode 1: highway-v0, seed {args.seed}, the oracle drives")
            frames: list[Any] = []
            rows = drive(client, args.seed, show=True, steps=args.steps, frames=frames)
            print("\nepisode 2: the same seed again (identical observations → cache)")
            replay = drive(client, args.seed, show=False, steps=args.steps)
            print(f"  {sum(r['source'] == 'cache' for r in replay)}/{len(replay)} from the cache")
            learned = []
            if args.surrogate_samples > 0:
                learned += surrogate_stage(url, out, args)
            before = metrics_summary(client.metrics())["answers_by_source"]
            if args.train_steps > 0:
                learned += train_and_evaluate(url, out, args)
            metrics_text = client.metrics()
            after = metrics_summary(metrics_text)["answers_by_source"]
    finally:
        stop(proc)

    crashed = any(r["crashed"] for r in rows)
    mean_speed = sum(r["speed"] for r in rows) / len(rows)
    lane_changes = sum(1 for a, b in itertools.pairwise(rows) if a["lane"] != b["lane"])
    from_cache = sum(1 for r in replay if r["source"] == "cache")
    summary = metrics_summary(metrics_text)
    with (out / "steps.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (out / "metrics.txt").write_text(metrics_text)
    result = {
        "seed": args.seed,
        "decisions": len(rows),
        "crashed": crashed,
        "mean_speed_mps": round(mean_speed, 2),
        "lane_changes": lane_changes,
        "replay_answered_from_cache": f"{from_cache}/{len(replay)}",
        "metrics": summary,
    }
    (out / "summary.json").write_text(json.dumps(result, indent=2))
    picture = frames and save_strip(frames, out / "episode.png")

    print(
        f"\nepisode 1: {len(rows)} decisions, {'CRASHED' if crashed else 'no collision'}, "
        f"mean speed {mean_speed:.1f} m/s, {lane_changes} lane changes"
    )
    print("oracle /metrics summary:")
    for source, n in sorted(summary["answers_by_source"].items()):
        mean = summary["mean_latency_ms"].get(source)
        print(f"  answers from {source:<9} {n:>5.0f}   mean latency {mean:.3f} ms")
    print(f"  cache hit ratio {summary.get('cache_hit_ratio', 0.0):.2f}")
    during = {k: after.get(k, 0.0) - before.get(k, 0.0) for k in after}
    asked = sum(during.values())
    if args.surrogate_samples > 0 and asked > 0:
        shares = ", ".join(
            f"{k} {100 * v / asked:.0f}%" for k, v in sorted(during.items(), key=lambda kv: -kv[1])
        )
        print(f"  during training and evaluation ({asked:.0f} answers): {shares}")
        result["answered_during_training"] = {k: int(v) for k, v in during.items()}
        (out / "summary.json").write_text(json.dumps(result, indent=2))
    written = [
        (out / "steps.csv", "the step table"),
        (out / "summary.json", "episode and metrics summary"),
        (out / "metrics.txt", "the raw Prometheus /metrics text"),
        (out / "oracle.log", "the service's log"),
        (cache_dir, "the oracle's answer cache (diskcache)"),
    ]
    if picture:
        written.insert(0, (out / "episode.png", f"the episode, a frame every {FRAME_EVERY} s"))
    written += learned
    print("\nwrote:")
    for path, what in written:
        print(f"  {path!s:<30} {what}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
