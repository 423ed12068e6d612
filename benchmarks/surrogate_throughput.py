"""Observations per second of ``/recommend/batch`` (batches of 256) on the surrogate tier.

One oracle process (one uvicorn worker) with a surrogate model loaded; the same wrk load
(batches of 256 distinct highway observations from random driving, cycled) is measured on
two chains of that same server, one after the other, in the same run:

* ``surrogate``: chain ``surrogate,heuristic`` with ``surrogate_min_confidence`` 0, so the
  surrogate answers every item (checked before measuring) — the figure of the target
  (>= 30,000 observations/s, issue 27);
* ``heuristic``: chain ``heuristic`` — the baseline of the same run (rule-based answers).

It also reports the model file's size (target <= 50 MB) and its load time in a fresh process
(target <= 0.5 s for the first load, the imports of numpy and scikit-learn's base apart).

    .venv/bin/python -m benchmarks.surrogate_throughput --model MODEL.skops
    .venv/bin/python -m benchmarks.surrogate_throughput --data labels.parquet   # fits one
    .venv/bin/python -m benchmarks.surrogate_throughput                        # labels 3000 first

On a busy machine, compare checkouts by CPU time instead: ``benchmarks.surrogate_throughput_cpu``
(the same batches through the ASGI app, in process, interleaved rounds).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from benchmarks._util import free_port, observations, publish, wait_ready
from benchmarks.recommend_throughput import serve, wrk

ROOT = Path(__file__).resolve().parent.parent
ADMIN = "bench-admin"
LOAD_TIMER = """
import json, sys, time
t0 = time.perf_counter()
from oracle_service.surrogate_model import load
t1 = time.perf_counter()
first = load(sys.argv[1])
t2 = time.perf_counter()
again = load(sys.argv[1])
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_load_s": t2 - t1, "reload_s": t3 - t2,
                  "size_mb": first.size_bytes / 1e6, "model": first.model_id}))
"""


def make_model(args: argparse.Namespace, work: Path) -> Path:
    if args.model is not None:
        return args.model
    data = args.data
    if data is None:
        data = work / "labels.parquet"
        print(f"labeling {args.samples} observations for a model ...", file=sys.stderr)
        subprocess.run(
            [sys.executable, "-m", "surrogate.dataset", "--samples", str(args.samples),
             "--out", str(data), "--quiet"],
            cwd=ROOT, check=True,
        )  # fmt: skip
    model = work / "model.skops"
    subprocess.run(
        [sys.executable, "-m", "surrogate.fit", "--data", str(data), "--features", "scene",
         "--model", "xgb", "--preprocessing", "scene", "--no-density-split",
         "--tsne-rows", "0", "--out", str(model)],
        cwd=ROOT, check=True,
    )  # fmt: skip
    return model


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=None, help="a surrogate model file")
    parser.add_argument("--data", type=Path, default=None, help="or a dataset to fit one on")
    parser.add_argument("--samples", type=int, default=3000, help="or label this many first")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--batches", type=int, default=8, help="distinct batch bodies cycled")
    parser.add_argument("--duration", type=int, default=10, help="[s] per wrk run")
    parser.add_argument("--connections", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if shutil.which("wrk") is None:
        print("wrk not found: apt-get install wrk", file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix="bench-surrogate-"))
    model = make_model(args, work).resolve()
    timing = json.loads(
        subprocess.run(
            [sys.executable, "-c", LOAD_TIMER, str(model)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )

    items = observations(args.batch * args.batches, seed=17, last_action=None)
    bodies = [{"items": items[i * args.batch : (i + 1) * args.batch]} for i in range(args.batches)]
    bodies_file = work / "bodies.ndjson"
    bodies_file.write_text("".join(json.dumps(b, separators=(",", ":")) + "\n" for b in bodies))

    env = dict(os.environ)
    env.update(
        ORACLE_CHAIN="surrogate,heuristic",
        ORACLE_CACHE_DIR=str(work / "cache"),
        ORACLE_SURROGATE_PATH=str(model),
        ORACLE_SURROGATE_MIN_CONFIDENCE="0",
        ORACLE_ADMIN_KEY=ADMIN,
    )
    env.pop("ORACLE_API_KEY", None)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    server = serve(["-m", "oracle_service", "--port", str(port)], env)
    chains = {
        "surrogate": (["surrogate", "heuristic"], 0.0),
        "heuristic": (["heuristic"], 0.0),
    }
    results: dict[str, list[float]] = {name: [] for name in chains}
    shares: dict[str, dict[str, int]] = {}
    try:
        wait_ready(url, timeout=60)
        with httpx.Client(base_url=url, timeout=60, headers={"X-Admin-Key": ADMIN}) as client:
            for _ in range(args.rounds):
                for name, (chain, min_conf) in chains.items():
                    client.put(
                        "/backend", json={"chain": chain, "surrogate_min_confidence": min_conf}
                    ).raise_for_status()
                    answered: dict[str, int] = {}
                    for body in bodies:  # warm-up, and who answers
                        reply = client.post("/recommend/batch", json=body)
                        reply.raise_for_status()
                        for item in reply.json()["items"]:
                            answered[item["source"]] = answered.get(item["source"], 0) + 1
                    if name == "surrogate" and set(answered) != {"surrogate"}:
                        raise RuntimeError(f"the surrogate did not answer everything: {answered}")
                    shares[name] = answered
                    rps = wrk(url, "/recommend/batch", bodies_file, args.duration, args.connections)
                    results[name].append(rps * args.batch)
                    print(
                        f"  {name:<10} {rps * args.batch:>9.0f} obs/s  {answered}", file=sys.stderr
                    )
    finally:
        server.terminate()
        server.wait(timeout=10)

    best = {name: max(values) for name, values in results.items()}
    median = {name: round(statistics.median(values)) for name, values in results.items()}
    report = {
        "date": time.strftime("%Y-%m-%d"),
        "cpus": os.cpu_count(),
        "batch": args.batch,
        "connections": args.connections,
        "duration_s": args.duration,
        "rounds": args.rounds,
        "obs_per_s": {k: round(v) for k, v in best.items()},
        "obs_per_s_median": median,
        "obs_per_s_by_round": {k: [round(x) for x in v] for k, v in results.items()},
        # Each round measured both chains within a minute: the ratio inside a round, median.
        "surrogate_vs_heuristic": round(
            statistics.median(
                s / h for s, h in zip(results["surrogate"], results["heuristic"], strict=True)
            ),
            3,
        ),
        "answered_by": shares,
        "model": timing,
    }
    headline = (
        f"/recommend/batch of {args.batch} on the surrogate tier: {median['surrogate']} obs/s,"
        f" median of {args.rounds} rounds {[round(x) for x in results['surrogate']]}"
        " (target >= 30,000);"
        f" {report['surrogate_vs_heuristic']:.2f} x the heuristic chain on the same server"
        f" ({median['heuristic']} obs/s). Model {timing['size_mb']:.1f} MB "
        f"(target <= 50), load {timing['first_load_s']:.2f} s + {timing['import_s']:.2f} s of "
        f"imports in a fresh process (target <= 0.5 s), reload {timing['reload_s']:.2f} s."
    )
    publish("surrogate_throughput", report, headline, args.json)
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
