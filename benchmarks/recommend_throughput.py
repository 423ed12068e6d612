"""Requests per second of ``/recommend`` answered from the cache, against a trivial endpoint.

Both servers run in the same way (one uvicorn worker, same event loop and HTTP parser, access
log off) and are loaded by the same wrk command, one after the other, in the same run:

* ``oracle``: the real service, chain ``cache,heuristic``, cache warmed with every body first,
  so every measured request is a cache hit (``source: "cache"``);
* ``trivial``: a FastAPI app whose ``POST /recommend`` takes the same body, validated by the
  same ``Observation`` model, and returns a constant ``Recommendation``;
* ``trivial-dict``: the same, but taking the body as a plain ``dict`` (no contract validation),
  reported for reference.

The figure is oracle req/s over trivial req/s (target >= 0.7). Service start-up (process start
to ``/ready`` answering 200) is measured too (target < 2 s).

    .venv/bin/python -m benchmarks.recommend_throughput [--duration 10] [--connections 32]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from benchmarks._util import free_port, observations, publish, wait_ready, warm

ROOT = Path(__file__).resolve().parent.parent

TRIVIAL_APP = textwrap.dedent(
    """
    from fastapi import FastAPI
    from oracle_service.contract.schemas import Observation, Recommendation

    app = FastAPI()
    CONST = Recommendation(action=1, label="IDLE", source="cache", confidence=1.0,
                           prompt_id="sha256:" + "0" * 64, latency_ms=0.0)

    @app.post("/recommend", response_model=Recommendation)
    async def recommend(observation: Observation) -> Recommendation:
        return CONST

    @app.post("/recommend_dict", response_model=Recommendation)
    async def recommend_dict(observation: dict) -> Recommendation:
        return CONST

    @app.get("/ready")
    async def ready() -> dict:
        return {"ready": True}
    """
)

WRK_SCRIPT = """
local bodies = {}
local i = 0
for line in io.lines("%s") do bodies[#bodies + 1] = line end
wrk.method = "POST"
wrk.headers["Content-Type"] = "application/json"
request = function()
  i = (i %% #bodies) + 1
  return wrk.format(nil, "%s", nil, bodies[i])
end
"""


def wrk(url: str, path: str, bodies_file: Path, duration: int, connections: int) -> float:
    script = Path(tempfile.mkstemp(suffix=".lua")[1])
    script.write_text(WRK_SCRIPT % (bodies_file, path))
    cmd = [
        "wrk", "-t1", f"-c{connections}", f"-d{duration}s", "--latency", "-s", str(script), url,
    ]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    errors = re.search(r"Non-2xx or 3xx responses: (\d+)", out)
    if errors:
        raise RuntimeError(f"{url}{path}: {errors.group(1)} non-2xx responses\n{out}")
    m = re.search(r"Requests/sec:\s+([\d.]+)", out)
    if not m:
        raise RuntimeError(f"could not read wrk output:\n{out}")
    return float(m.group(1))


def serve(args: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, *args], cwd=ROOT, env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=int, default=10, help="[s] per wrk run")
    parser.add_argument("--connections", type=int, default=32)
    parser.add_argument("--bodies", type=int, default=64, help="distinct observations cycled")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds per server")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    if shutil.which("wrk") is None:
        print("wrk not found: apt-get install wrk", file=sys.stderr)
        return 2

    bodies = observations(args.bodies, seed=5)
    work = Path(tempfile.mkdtemp(prefix="bench-recommend-"))
    bodies_file = work / "bodies.ndjson"
    bodies_file.write_text("".join(json.dumps(b, separators=(",", ":")) + "\n" for b in bodies))
    (work / "trivial_app.py").write_text(TRIVIAL_APP)

    env = dict(os.environ)
    env.update(ORACLE_CHAIN="cache,heuristic", ORACLE_CACHE_DIR=str(work / "cache"))
    env["PYTHONPATH"] = f"{work}:{ROOT}"
    oracle_port, trivial_port = free_port(), free_port()
    uvicorn_args = ["--log-level", "warning", "--no-access-log"]

    started = time.perf_counter()
    oracle = serve(["-m", "oracle_service", "--port", str(oracle_port)], env)
    startup = wait_ready(f"http://127.0.0.1:{oracle_port}")
    startup_total = time.perf_counter() - started
    trivial = serve(
        ["-m", "uvicorn", "trivial_app:app", "--port", str(trivial_port), *uvicorn_args], env
    )
    try:
        wait_ready(f"http://127.0.0.1:{trivial_port}")
        oracle_url = f"http://127.0.0.1:{oracle_port}"
        warm(oracle_url, bodies)  # the cache's writes are deferred: asked until all are cached
        results: dict[str, list[float]] = {"oracle": [], "trivial": [], "trivial-dict": []}
        for _ in range(args.rounds):
            for name, url, path in (
                ("oracle", oracle_url, "/recommend"),
                ("trivial", f"http://127.0.0.1:{trivial_port}", "/recommend"),
                ("trivial-dict", f"http://127.0.0.1:{trivial_port}", "/recommend_dict"),
            ):
                rps = wrk(url, path, bodies_file, args.duration, args.connections)
                results[name].append(rps)
                print(f"  {name:<13} {rps:>9.0f} req/s", file=sys.stderr)
    finally:
        for proc in (oracle, trivial):
            proc.terminate()
            proc.wait(timeout=10)

    best = {name: max(values) for name, values in results.items()}
    # Each round's servers ran within a minute of each other: the ratio inside a round is the
    # one this box's drift over minutes disturbs least, and the headline is their median.
    by_round = [round(o / t, 3) for o, t in zip(results["oracle"], results["trivial"], strict=True)]
    by_round_dict = [
        round(o / t, 3) for o, t in zip(results["oracle"], results["trivial-dict"], strict=True)
    ]
    report = {
        "date": time.strftime("%Y-%m-%d"),
        "cpus": os.cpu_count(),
        "connections": args.connections,
        "duration_s": args.duration,
        "rounds": args.rounds,
        "req_per_s": {k: round(v) for k, v in best.items()},
        "req_per_s_by_round": {k: [round(x) for x in v] for k, v in results.items()},
        "ratio_vs_trivial": round(statistics.median(by_round), 3),
        "ratio_vs_trivial_by_round": by_round,
        "ratio_vs_trivial_best": round(best["oracle"] / best["trivial"], 3),
        "ratio_vs_trivial_dict": round(statistics.median(by_round_dict), 3),
        "startup_to_ready_s": round(startup, 3),
        "startup_process_to_ready_s": round(startup_total, 3),
    }
    headline = (
        f"/recommend from cache: {report['ratio_vs_trivial']:.2f} x the trivial endpoint, median"
        f" of {args.rounds} rounds {by_round} (best {best['oracle']:.0f} vs"
        f" {best['trivial']:.0f} req/s; target >= 0.70);"
        f" start-up to /ready {startup_total:.2f} s (target < 2 s)"
    )
    publish("recommend_throughput", report, headline, args.json)
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
