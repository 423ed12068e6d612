"""Oracle replicas on one Redis (issue 16): what the shared store and the balancer cost, each
against its baseline measured in the same run. Everything measured is the oracle's own code.

* ``store``: ``/recommend`` answered from the Redis store (``ORACLE_STORE``) against the
  embedded store's disk cache, one replica each, ``ORACLE_MEMORY_CACHE_ENTRIES=0`` on both (so
  that the store itself answers), the same bodies warmed into each store first (the warm-up
  must leave ``oracle:*`` keys in Redis); one wrk load per arm, the arms interleaved in rounds.
  Figure: Redis req/s over files req/s, the median of the rounds' ratios (target >= 0.6).
* ``balancer``: three replicas on one Redis (``ORACLE_STORE``, each its own cache directory)
  behind ``deploy/nginx/nginx.conf`` (Debian's nginx) against one replica asked directly, and
  that replica behind nginx alone (the balancer's own cost). Reported, no target: wrk, nginx
  and the replicas share this machine's cores.
* ``ledger``: the LLM link's bookkeeping per call, in ms. The app's ``claude`` link, built by
  ``build_links`` on a ledger opened as the app opens it, its provider answering at once, is
  timed per ``answer`` with no ledger (``bare``), on the SQLite ledger with the in-process
  single-flight (``sqlite``), and on the store's ledger with the cross-replica lock besides
  (``redis``: lock taken, reserved, settled, lock given back). The overhead is an arm's median
  less bare's, against the 1.5 s of an LLM call.

Redis runs as compose runs it (append-only file fsynced on every write).

    .venv/bin/python -m benchmarks.replicas [--parts store,balancer,ledger] [--duration 10]
        [--rounds 3] [--connections 32] [--bodies 64] [--calls 2000]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

from benchmarks._util import free_port, observations, publish, warm
from benchmarks.recommend_throughput import wrk
from common.processes import stop
from fakes.servers import Balancer, RedisProcess, find_nginx
from oracle_service.budget import Usage
from oracle_service.cache import AnswerCache
from oracle_service.contract.schemas import Observation
from oracle_service.http.composition import build_links, open_ledger, open_shared
from oracle_service.links.base import Answer, Query
from oracle_service.links.llm import Completion, LLMLink
from oracle_service.settings import Settings
from oracle_service.store.connection import connect, key
from trainer.oracle_process import spawn_ready

LLM_CALL_S = 1.5  # the latency of the fake Claude of the LLM benchmarks


@contextlib.contextmanager
def oracle(work: Path, name: str, cache_dir: Path, **env: str) -> Iterator[str]:
    """One ``python -m oracle_service`` (chain ``cache,heuristic``) on a free port; its URL."""
    log_path = work / f"{name}.log"
    with log_path.open("ab") as log:
        process, url = spawn_ready(cache_dir, log, "cache,heuristic", env, log_path=log_path)
    try:
        yield url
    finally:
        stop(process)


def redis_answers(url: str, expected: int, timeout: float = 10.0) -> int:
    """How many answers the store's hash (``oracle:answers``) holds, once it holds ``expected``
    (the cache's writes are deferred); RuntimeError when it does not within ``timeout``."""
    client = connect(url)
    try:
        deadline = time.monotonic() + timeout
        while (held := int(client.hlen(key("answers")))) < expected:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the warm-up left {held} of {expected} answers in Redis")
            time.sleep(0.1)
        return held
    finally:
        client.close()


def rounds(arms: dict[str, str], bodies_file: Path, args: argparse.Namespace) -> dict[str, list]:
    """req/s of each arm (name -> URL), every round loading each arm once, in turn."""
    results: dict[str, list[float]] = {name: [] for name in arms}
    for n in range(args.rounds):
        for name, url in arms.items():
            rps = wrk(url, "/recommend", bodies_file, args.duration, args.connections)
            results[name].append(rps)
            print(f"  round {n + 1} {name:<12} {rps:>9.0f} req/s", file=sys.stderr)
    return results


def ratios(results: dict[str, list[float]], arm: str, baseline: str) -> list[float]:
    return [round(a / b, 3) for a, b in zip(results[arm], results[baseline], strict=True)]


def store_part(work: Path, redis: RedisProcess, bodies: list, bodies_file: Path, args) -> dict:
    no_memory = {"ORACLE_MEMORY_CACHE_ENTRIES": "0"}
    with (
        oracle(work, "files", work / "cache-files", **no_memory) as files,
        oracle(work, "redis", work / "cache-redis", ORACLE_STORE=redis.url, **no_memory) as red,
    ):
        warm(files, bodies)
        warm(red, bodies)
        held = redis_answers(redis.url, len(bodies))
        results = rounds({"files": files, "redis": red}, bodies_file, args)
    by_round = ratios(results, "redis", "files")
    return {
        "redis_answers_after_warm_up": held,
        "req_per_s_by_round": {k: [round(x) for x in v] for k, v in results.items()},
        "ratio_redis_vs_files": round(statistics.median(by_round), 3),
        "ratio_by_round": by_round,
        "target": 0.6,
    }


def balancer_part(work: Path, redis: RedisProcess, bodies: list, bodies_file: Path, args) -> dict:
    with contextlib.ExitStack() as stack:
        urls = [
            stack.enter_context(
                oracle(work, f"replica-{i}", work / f"cache-replica-{i}", ORACLE_STORE=redis.url)
            )
            for i in range(3)
        ]
        for url in urls:
            warm(url, bodies)
        one = Balancer(urls[:1], work / "nginx-1", free_port(), access_log=False)
        three = Balancer(urls, work / "nginx-3", free_port(), access_log=False)
        stack.enter_context(one)
        stack.enter_context(three)
        warm(three.url, bodies)
        arms = {"direct-1": urls[0], "nginx-1": one.url, "nginx-3": three.url}
        results = rounds(arms, bodies_file, args)
    three_by_round = ratios(results, "nginx-3", "direct-1")
    return {
        "store": "redis (one ORACLE_STORE, a cache directory each)",
        "req_per_s_by_round": {k: [round(x) for x in v] for k, v in results.items()},
        "ratio_nginx3_vs_direct1": round(statistics.median(three_by_round), 3),
        "ratio_nginx1_vs_direct1": round(
            statistics.median(ratios(results, "nginx-1", "direct-1")), 3
        ),
        "ratio_nginx3_vs_direct1_by_round": three_by_round,
    }


# -- ledger ---------------------------------------------------------------------------------
LEDGER_ARMS = ("bare", "sqlite", "redis")


async def instant(system: str, messages: list[dict[str, str]]) -> Completion:
    """The provider's reply, at once: what is left of a call is the link's own work."""
    return Completion(text="Final decision: IDLE", usage=Usage(900, 20))


@contextlib.asynccontextmanager
async def llm_link(work: Path, arm: str, redis_url: str) -> AsyncIterator[LLMLink]:
    """The app's ``claude`` link (``build_links``), its ledger and single-flight opened as the
    app opens them (``open_shared``, ``open_ledger``): ``sqlite`` the embedded ledger and the
    in-process single-flight, ``redis`` the store's ledger and cross-replica lock besides,
    ``bare`` the same link with no ledger. Its requests answer at once (:func:`instant`)."""
    settings = Settings(
        _env_file=None,  # type: ignore[call-arg]
        cache_dir=work / f"ledger-{arm}",
        store=redis_url if arm == "redis" else None,
        anthropic_api_key="not-sent",  # type: ignore[arg-type]
        budget_usd=None,
        budget_calls=None,
    )
    shared = open_shared(settings)
    ledger, error = open_ledger(settings, shared)
    if ledger is None:
        raise RuntimeError(f"ledger {arm}: {error}")
    cache = AnswerCache(settings.cache_dir, memory_entries=0)
    flights = shared.flights if shared is not None else None
    link = build_links(settings, cache, ledger, None, None, flights)["claude"]
    if not isinstance(link, LLMLink):
        raise RuntimeError(f"ledger {arm}: the claude link is a {type(link).__name__}")
    link.request = instant  # type: ignore[method-assign]
    if arm == "bare":
        link.ledger = None
    try:
        yield link
    finally:
        await ledger.aclose()
        if shared is not None:
            await shared.aclose()


async def timed_calls(link: LLMLink, base: Query, tag: str, calls: int) -> list[float]:
    """ms of each of ``calls`` ``link.answer`` on distinct prompt ids (no call joins another)."""
    out = []
    for i in range(calls):
        query = Query(base.observation, base.teacher_model, prompt_id=f"{base.prompt_id}-{tag}-{i}")
        start = time.perf_counter_ns()
        result = await link.answer(query)
        out.append((time.perf_counter_ns() - start) / 1e6)
        if not isinstance(result, Answer):
            raise RuntimeError(f"the {tag} link passed instead of answering: {result}")
    return out


def summary(ms: list[float]) -> dict[str, float]:
    ms = sorted(ms)
    return {
        "median_ms": round(statistics.median(ms), 4),
        "p99_ms": round(ms[(99 * (len(ms) - 1)) // 100], 4),
    }


async def _ledger(work: Path, redis_url: str, body: dict, args: argparse.Namespace) -> dict:
    times: dict[str, list[float]] = {arm: [] for arm in LEDGER_ARMS}
    async with contextlib.AsyncExitStack() as stack:
        links = {a: await stack.enter_async_context(llm_link(work, a, redis_url)) for a in times}
        base = Query.of(Observation.model_validate(body), links["bare"].model)
        for n in range(args.rounds):
            for arm, link in links.items():
                times[arm] += await timed_calls(link, base, f"{arm}-{n}", args.calls)
        states = {}
        for arm in ("sqlite", "redis"):
            ledger = links[arm].ledger
            if ledger is None:
                raise RuntimeError(f"ledger {arm}: the link has no ledger")
            states[arm] = await ledger.state()
    report: dict[str, Any] = {"calls_per_round": args.calls, "llm_call_s": LLM_CALL_S}
    report["bare"] = summary(times["bare"])
    for arm in ("sqlite", "redis"):
        figures = summary(times[arm])
        overhead = figures["median_ms"] - report["bare"]["median_ms"]
        figures["overhead_ms"] = round(overhead, 4)
        figures["share_of_llm_call"] = round(overhead / (LLM_CALL_S * 1000), 6)
        figures["calls_counted"] = states[arm].calls
        report[arm] = figures
    return report


def ledger_part(work: Path, redis_url: str, body: dict, args: argparse.Namespace) -> dict:
    """Per call of the LLM link, in ms: its bookkeeping on each ledger (the link's time on it
    less its time with no ledger, medians), against the :data:`LLM_CALL_S` of a call."""
    return asyncio.run(_ledger(work, redis_url, body, args))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--parts", default="store,balancer,ledger")
    parser.add_argument("--duration", type=int, default=10, help="[s] per wrk run")
    parser.add_argument("--connections", type=int, default=32)
    parser.add_argument("--bodies", type=int, default=64, help="distinct observations cycled")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds")
    parser.add_argument("--calls", type=int, default=2000, help="ledger calls per arm and round")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    parts = args.parts.split(",")
    if unknown := set(parts) - {"store", "balancer", "ledger"}:
        parser.error(f"unknown --parts {sorted(unknown)}; choose from store,balancer,ledger")
    needed = ["redis-server"] + (["wrk"] if {"store", "balancer"} & set(parts) else [])
    missing = [t for t in needed if shutil.which(t) is None]
    if "balancer" in parts and find_nginx() is None:
        missing.append("nginx")
    if missing:
        print(f"missing {', '.join(missing)}: apt-get install {' '.join(missing)}", file=sys.stderr)
        return 2

    work = Path(tempfile.mkdtemp(prefix="bench-replicas-"))
    bodies = observations(args.bodies, seed=7)
    bodies_file = work / "bodies.ndjson"
    bodies_file.write_text("".join(json.dumps(b, separators=(",", ":")) + "\n" for b in bodies))
    report: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d"),
        "cpus": os.cpu_count(),
        "connections": args.connections,
        "duration_s": args.duration,
        "rounds": args.rounds,
    }
    try:
        with RedisProcess(work / "redis", free_port()) as redis:
            if "store" in parts:
                report["store"] = store_part(work, redis, bodies, bodies_file, args)
            if "balancer" in parts:
                report["balancer"] = balancer_part(work, redis, bodies, bodies_file, args)
            if "ledger" in parts:
                report["ledger"] = ledger_part(work, redis.url, bodies[0], args)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    publish("replicas", report, headline(report), args.json)
    return 0


def headline(report: dict[str, Any]) -> str:
    words = []
    store = report.get("store")
    if store is not None:
        words.append(
            f"/recommend from Redis: {store['ratio_redis_vs_files']:.2f} x the disk cache "
            f"(rounds {store['ratio_by_round']}; target >= 0.60)"
        )
    balancer = report.get("balancer")
    if balancer is not None:
        words.append(
            f"three replicas on one Redis behind nginx: {balancer['ratio_nginx3_vs_direct1']:.2f}"
            f" x one direct (one behind nginx: {balancer['ratio_nginx1_vs_direct1']:.2f} x)"
        )
    ledger = report.get("ledger")
    if ledger is not None:
        for arm in ("sqlite", "redis"):
            words.append(
                f"LLM link bookkeeping {arm}: {ledger[arm]['overhead_ms']:.3f} ms per call "
                f"({100 * ledger[arm]['share_of_llm_call']:.3f}% of a {LLM_CALL_S} s call)"
            )
    return "; ".join(words)


if __name__ == "__main__":
    sys.exit(main())
