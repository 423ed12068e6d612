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

**Against another commit** (``--tree``, given once per checkout, ``.`` for this one): each
checkout's oracle is loaded in the same rounds, in an order that alternates from round to
round, against **one** trivial endpoint, this checkout's. A checkout's own trivial endpoint
would not do as the yardstick: it validates that checkout's ``Observation``, whose cost changes
with the contract's code (the lane check's fast path made this checkout's trivial endpoint
faster than f024cc8's, which lowered the ratio of an oracle that had not become slower). Each
oracle is reported with its ratio to the common trivial endpoint, its ratio to the first
checkout's oracle round by round, and the server's CPU time per request (from
``/proc/<pid>/stat``, over the same wrk run: on a box that another job loads, it moves far
less than a throughput does)::

    git worktree add /tmp/wt-old <commit>
    .venv/bin/python -m benchmarks.recommend_throughput --tree /tmp/wt-old --tree . --rounds 5

A comparison is printed, and written only where ``--json`` names a file: the headline figure
in ``benchmarks/results/`` stays the single-checkout one.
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
from dataclasses import dataclass, field
from pathlib import Path

from benchmarks._util import free_port, observations, publish, wait_ready, warm
from common.processes import cpu_seconds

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
    """Requests per second of one wrk run of ``path`` cycling ``bodies_file``'s bodies."""
    return wrk_run(url, path, bodies_file, duration, connections)[0]


def wrk_run(
    url: str, path: str, bodies_file: Path, duration: int, connections: int
) -> tuple[float, int]:
    """One wrk run: its requests per second and the number of requests it completed."""
    script = Path(tempfile.mkstemp(suffix=".lua")[1])
    script.write_text(WRK_SCRIPT % (bodies_file, path))
    cmd = [
        "wrk", "-t1", f"-c{connections}", f"-d{duration}s", "--latency", "-s", str(script), url,
    ]  # fmt: skip
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    finally:
        script.unlink(missing_ok=True)
    errors = re.search(r"Non-2xx or 3xx responses: (\d+)", out)
    if errors:
        raise RuntimeError(f"{url}{path}: {errors.group(1)} non-2xx responses\n{out}")
    m = re.search(r"Requests/sec:\s+([\d.]+)", out)
    done = re.search(r"(\d+) requests in", out)
    if not m or not done:
        raise RuntimeError(f"could not read wrk output:\n{out}")
    return float(m.group(1)), int(done.group(1))


def serve(args: list[str], env: dict[str, str], cwd: Path = ROOT) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, *args], cwd=cwd, env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip


@dataclass
class Server:
    """One server under load: its process, where it answers, and what each round measured."""

    name: str
    proc: subprocess.Popen[bytes]
    url: str
    path: str
    rps: list[float] = field(default_factory=list)
    cpu_us: list[float] = field(default_factory=list)  # server CPU per request, when known

    def load(self, bodies_file: Path, duration: int, connections: int) -> float:
        before = cpu_seconds(self.proc.pid)
        rps, done = wrk_run(self.url, self.path, bodies_file, duration, connections)
        after = cpu_seconds(self.proc.pid)
        self.rps.append(rps)
        if before is not None and after is not None and done:
            self.cpu_us.append((after - before) / done * 1e6)
        return rps


def checkout(path: str) -> Path:
    """``--tree``'s checkout, checked to hold the service."""
    tree = Path(path).resolve()
    if not (tree / "oracle_service" / "__main__.py").is_file():
        raise SystemExit(f"--tree {path}: no oracle_service/__main__.py there (not a checkout)")
    return tree


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=int, default=10, help="[s] per wrk run")
    parser.add_argument("--connections", type=int, default=32)
    parser.add_argument("--bodies", type=int, default=64, help="distinct observations cycled")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds per server")
    parser.add_argument(
        "--tree",
        action="append",
        default=[],
        metavar="CHECKOUT",
        help="compare the oracles of these checkouts ('.' for this one), each against this "
        "checkout's trivial endpoint (see the module's docstring)",
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    if args.rounds < 1 or args.duration < 1:
        parser.error("--rounds and --duration must be at least 1")
    trees = [checkout(t) for t in args.tree]
    if len(set(trees)) != len(trees):
        parser.error("--tree: a checkout is named twice")
    if shutil.which("wrk") is None:
        print("wrk not found: apt-get install wrk", file=sys.stderr)
        return 2

    bodies = observations(args.bodies, seed=5)
    work = Path(tempfile.mkdtemp(prefix="bench-recommend-"))
    bodies_file = work / "bodies.ndjson"
    bodies_file.write_text("".join(json.dumps(b, separators=(",", ":")) + "\n" for b in bodies))
    (work / "trivial_app.py").write_text(TRIVIAL_APP)

    oracles: list[Server] = []
    servers: list[Server] = []
    startups: list[tuple[float, float]] = []
    try:
        for i, tree in enumerate(trees or [ROOT]):
            env = dict(os.environ)
            env.update(ORACLE_CHAIN="cache,heuristic", ORACLE_CACHE_DIR=str(work / f"cache{i}"))
            env["PYTHONPATH"] = str(tree)
            port = free_port()
            started = time.perf_counter()
            proc = serve(["-m", "oracle_service", "--port", str(port)], env, cwd=tree)
            name = "oracle" if not trees else str(tree)
            oracles.append(Server(name, proc, f"http://127.0.0.1:{port}", "/recommend"))
            startup = wait_ready(oracles[-1].url)
            startups.append((startup, time.perf_counter() - started))
        env = dict(os.environ)
        env["PYTHONPATH"] = f"{work}:{ROOT}"
        trivial_port = free_port()
        uvicorn_args = ["--log-level", "warning", "--no-access-log"]
        trivial = serve(
            ["-m", "uvicorn", "trivial_app:app", "--port", str(trivial_port), *uvicorn_args], env
        )
        trivial_url = f"http://127.0.0.1:{trivial_port}"
        servers = [
            *oracles,
            Server("trivial", trivial, trivial_url, "/recommend"),
            Server("trivial-dict", trivial, trivial_url, "/recommend_dict"),
        ]
        wait_ready(trivial_url)
        for oracle in oracles:
            warm(oracle.url, bodies)  # the cache's writes are deferred: asked until all cached
        for r in range(args.rounds):
            # Alternate the order, so that a drift of the machine's speed falls on all alike.
            for server in servers if r % 2 == 0 else servers[::-1]:
                rps = server.load(bodies_file, args.duration, args.connections)
                print(f"  {server.name:<13} {rps:>9.0f} req/s", file=sys.stderr)
    finally:
        for proc in {id(s.proc): s.proc for s in servers or oracles}.values():
            proc.terminate()
            proc.wait(timeout=10)
        shutil.rmtree(work, ignore_errors=True)

    if trees:
        return compare(oracles, servers[-2], args)
    oracle, trivial_server, trivial_dict = servers
    results = {s.name: s.rps for s in servers}
    best = {name: max(values) for name, values in results.items()}
    # Each round's servers ran within a minute of each other: the ratio inside a round is the
    # one this box's drift over minutes disturbs least, and the headline is their median.
    by_round = ratios(oracle.rps, trivial_server.rps)
    by_round_dict = ratios(oracle.rps, trivial_dict.rps)
    startup, startup_total = startups[0]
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
        "server_cpu_us_per_request": cpu_medians([oracle, trivial_server, trivial_dict]),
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
    return 0


def ratios(over: list[float], under: list[float]) -> list[float]:
    """``over / under`` round by round, to three places."""
    return [round(o / u, 3) for o, u in zip(over, under, strict=True)]


def cpu_medians(servers: list[Server]) -> dict[str, float | None]:
    """Each server's median CPU time per request [us] over the rounds (None without /proc)."""
    return {s.name: round(statistics.median(s.cpu_us), 1) if s.cpu_us else None for s in servers}


def compare(oracles: list[Server], trivial: Server, args: argparse.Namespace) -> int:
    """Report ``--tree``'s comparison: each checkout's oracle against the common trivial
    endpoint and against the first checkout's oracle, round by round."""
    first = oracles[0]
    rows = {}
    for oracle in oracles:
        vs_trivial = ratios(oracle.rps, trivial.rps)
        vs_first = ratios(oracle.rps, first.rps)
        cpu_vs_first = (
            ratios(oracle.cpu_us, first.cpu_us) if oracle.cpu_us and first.cpu_us else None
        )
        rows[oracle.name] = {
            "req_per_s_by_round": [round(x) for x in oracle.rps],
            "ratio_vs_trivial": round(statistics.median(vs_trivial), 3),
            "ratio_vs_trivial_by_round": vs_trivial,
            "req_per_s_vs_first": round(statistics.median(vs_first), 3),
            "req_per_s_vs_first_by_round": vs_first,
            "server_cpu_us_per_request": cpu_medians([oracle])[oracle.name],
            "server_cpu_vs_first": (
                round(statistics.median(cpu_vs_first), 3) if cpu_vs_first else None
            ),
        }
    report = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "cpus": os.cpu_count(),
        "connections": args.connections,
        "duration_s": args.duration,
        "rounds": args.rounds,
        "trivial": {
            "checkout": str(ROOT),
            "req_per_s_by_round": [round(x) for x in trivial.rps],
            "server_cpu_us_per_request": cpu_medians([trivial])["trivial"],
        },
        "oracles": rows,
    }
    print(json.dumps(report, indent=2))
    print()
    for name, row in rows.items():
        cpu = row["server_cpu_us_per_request"]
        print(
            f"{name}: {row['ratio_vs_trivial']:.3f} x the trivial endpoint "
            f"{row['ratio_vs_trivial_by_round']}; {row['req_per_s_vs_first']:.3f} x the first "
            f"checkout's req/s {row['req_per_s_vs_first_by_round']}; "
            + (f"{cpu:.1f} us of server CPU a request" if cpu is not None else "no /proc")
        )
    if args.json is not None:
        from common.files import write_atomically

        write_atomically(args.json, json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
