"""Many clients, one slow and flaky LLM, one budget: does the oracle keep its promises?

The fake Claude server of ``fakes`` answers after ``--latency`` seconds and answers
``--fault-rate`` of the calls with 529 ``overloaded_error``. ``--clients`` threads each ask the
real oracle (``python -m oracle_service`` on loopback, chain ``cache,claude,heuristic``)
``--per-client`` distinct highway-env observations, one after another. Reported:

* every request answered (and by whom),
* wall time against the ideal ``distinct prompts x latency / ORACLE_LLM_CONCURRENCY``
  (the figure: the ratio, target <= 1.5),
* the ledger's spend against the fake's own usage (they must be equal),
* p50 / p99 of the request latency.

    .venv/bin/python -m benchmarks.llm_budget [--clients 8] [--per-client 200] [--latency 1.5]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

from benchmarks._util import free_port, observations, publish, wait_ready
from fakes import FakeAnthropic
from oracle_service.budget import Usage
from oracle_service.budget.pricing import price_for
from trainer.oracle_process import spawn

ROOT = Path(__file__).resolve().parent.parent
MODEL = "claude-sonnet-5-5"
ANSWER = "Keeping a safe distance to the vehicle ahead.\nFinal decision: IDLE"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--per-client", type=int, default=200)
    parser.add_argument("--latency", type=float, default=1.5, help="[s] of the fake LLM")
    parser.add_argument("--fault-rate", type=float, default=0.10, help="share of calls that 529")
    parser.add_argument("--concurrency", type=int, default=8, help="ORACLE_LLM_CONCURRENCY")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    print("collecting observations ...", file=sys.stderr)
    work = [
        observations(args.per_client, seed=100 + c, density=1.5, last_action=None)
        for c in range(args.clients)
    ]
    cache_dir = Path(tempfile.mkdtemp(prefix="bench-llm-"))
    fake = FakeAnthropic(
        answer=ANSWER,
        latency=args.latency,
        fault_rate=args.fault_rate,
        fault_kinds=["529"],
        retry_after=0.0,
        seed=1,
    )
    with fake:
        port = free_port()
        server = spawn(
            port,
            cache_dir,
            subprocess.DEVNULL,
            "cache,claude,heuristic",
            ANTHROPIC_API_KEY="sk-bench",
            ANTHROPIC_BASE_URL=fake.url,
            ORACLE_CLAUDE_MODEL=MODEL,
            ORACLE_LLM_CONCURRENCY=str(args.concurrency),
            ORACLE_LLM_RETRIES="5",
        )
        url = f"http://127.0.0.1:{port}"
        try:
            wait_ready(url)
            latencies: list[float] = []
            sources: dict[str, int] = {}
            prompt_ids: set[str] = set()
            errors: list[str] = []
            lock = threading.Lock()

            def client(bodies: list[dict[str, Any]]) -> None:
                with httpx.Client(base_url=url, timeout=120) as http:
                    for body in bodies:
                        t0 = time.perf_counter()
                        response = http.post("/recommend", json=body)
                        elapsed = time.perf_counter() - t0
                        with lock:
                            if response.status_code != 200:
                                errors.append(f"{response.status_code}: {response.text[:200]}")
                                continue
                            rec = response.json()
                            latencies.append(elapsed)
                            sources[rec["source"]] = sources.get(rec["source"], 0) + 1
                            prompt_ids.add(rec["prompt_id"])

            print(f"{args.clients} clients x {args.per_client} observations ...", file=sys.stderr)
            start = time.perf_counter()
            threads = [threading.Thread(target=client, args=(w,)) for w in work]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            wall = time.perf_counter() - start
            budget = httpx.get(url + "/budget").json()
        finally:
            server.terminate()
            server.wait(timeout=10)
        tokens = ("input", "output", "cache_creation_input", "cache_read_input")  # Usage's order
        usage = Usage(*(fake.usage[f"{kind}_tokens"] for kind in tokens))
        fake_cost = price_for(MODEL).cost(usage)
        calls, ok_calls = fake.calls, fake.ok_calls

    distinct = len(prompt_ids)
    ideal = distinct * args.latency / args.concurrency
    latencies.sort()
    report = {
        "date": time.strftime("%Y-%m-%d"),
        "clients": args.clients,
        "per_client": args.per_client,
        "requests": args.clients * args.per_client,
        "answered": len(latencies),
        "errors": len(errors),
        "sources": sources,
        "distinct_prompts": distinct,
        "llm_calls": calls,
        "llm_answers": ok_calls,
        "concurrency": args.concurrency,
        "latency_s": args.latency,
        "fault_rate": args.fault_rate,
        "wall_s": round(wall, 2),
        "ideal_s": round(ideal, 2),
        "wall_over_ideal": round(wall / ideal, 3),
        "p50_s": round(statistics.median(latencies), 3),
        "p99_s": round(latencies[int(0.99 * (len(latencies) - 1))], 3),
        "ledger_spent_usd": budget["spent_usd"],
        "fake_usage_usd": fake_cost,
        "ledger_calls": budget["calls"],
    }
    same = abs(budget["spent_usd"] - fake_cost) < 1e-9
    first_error = errors[0] if errors else "no errors"
    headline = (
        f"{len(latencies)}/{report['requests']} answered ({first_error});"
        f" wall {wall:.1f} s = {wall / ideal:.2f} x ideal {ideal:.1f} s (target <= 1.5);"
        f" spend {'equals' if same else 'DIFFERS FROM'} the fake's usage"
        f" (${budget['spent_usd']:.4f} vs ${fake_cost:.4f}); p50 {report['p50_s']} s,"
        f" p99 {report['p99_s']} s"
    )
    publish("llm_budget", report, headline, args.json)
    return 0 if same and not errors else 1


if __name__ == "__main__":
    sys.exit(main())
