"""``python -m surrogate.dataset``: simulate highway traffic, label it through the oracle, save it.

The thesis's recipe: every episode draws the four knobs (vehicles density, initial spacing,
initial lane, ego spacing) at random; every observation of the episode is sent to the oracle for
the action a careful driver would take; the observations, the env settings, the episode and the
label are saved. Here the labeling goes through the oracle's persisted ``/label`` jobs, so an
LLM backend is paid once per distinct prompt and a crash of either side loses nothing.

The parts: :mod:`surrogate.simulation` (the settings, :class:`DatasetConfig`, and the episodes),
:mod:`surrogate.labeling` (the ``/label`` jobs and the resumable ``<out>.parts/`` folder), and
this command line, which also re-exports their public names.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

from surrogate.errors import DatasetMismatch, SurrogateError
from surrogate.labeling import COLUMNS, JOB_ITEMS, Parts, build, label_chunk
from surrogate.simulation import POLICIES, DatasetConfig, simulate_chunk
from trainer.client import OracleClient
from trainer.errors import OracleRequestFailed

__all__ = [
    "COLUMNS", "JOB_ITEMS", "POLICIES", "DatasetConfig", "Parts", "build", "label_chunk",
    "main", "parse_args", "simulate_chunk",
]  # fmt: skip


def _pair(kind: type) -> Any:
    def parse(text: str) -> tuple[Any, Any]:
        values = [kind(v) for v in text.replace(",", " ").split()]
        if len(values) == 1:
            values *= 2
        if len(values) != 2:
            raise argparse.ArgumentTypeError(f"expected LOW,HIGH or one value, got {text!r}")
        return values[0], values[1]

    return parse


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    d = DatasetConfig()
    p = argparse.ArgumentParser(
        prog="python -m surrogate.dataset",
        description="Simulate highway episodes with the thesis's knobs drawn at random, label "
        "every observation through the oracle's /label jobs, save Parquet (resumable).",
    )
    p.add_argument("--out", type=Path, default=Path("data/labels.parquet"))
    p.add_argument("--samples", type=int, default=d.samples)
    p.add_argument(
        "--backend",
        default=d.backend,
        help="link to label with: heuristic, claude, openai, surrogate, or 'chain' for the "
        "oracle's current answer chain (default: heuristic)",
    )
    p.add_argument(
        "--oracle-url",
        default=None,
        help="a running oracle; default: start a local one with the heuristic driver",
    )
    p.add_argument("--api-key", default=os.environ.get("ORACLE_API_KEY"))
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--policy", choices=POLICIES, default=d.policy)
    p.add_argument("--epsilon", type=float, default=d.epsilon)
    p.add_argument("--density", type=_pair(float), default=d.vehicles_density, metavar="LOW,HIGH")
    p.add_argument(
        "--initial-spacing", type=_pair(float), default=d.initial_spacing, metavar="LOW,HIGH"
    )
    p.add_argument("--ego-spacing", type=_pair(float), default=d.ego_spacing, metavar="LOW,HIGH")
    p.add_argument("--initial-lane", type=_pair(int), default=d.initial_lane, metavar="LOW,HIGH")
    p.add_argument("--lanes", type=int, default=d.lanes_count)
    p.add_argument("--duration", type=int, default=d.duration, help="[s] per episode")
    p.add_argument("--chunk-episodes", type=int, default=d.chunk_episodes)
    p.add_argument("--cache-dir", type=Path, default=None, help="of the local oracle")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="simulation processes")
    p.add_argument("--fresh", action="store_true", help="discard the parts of an earlier run")
    p.add_argument("--quiet", action="store_true")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)
    try:
        config = DatasetConfig(
            samples=args.samples,
            seed=args.seed,
            backend=None if args.backend == "chain" else args.backend,
            policy=args.policy,
            epsilon=args.epsilon,
            vehicles_density=args.density,
            initial_spacing=args.initial_spacing,
            ego_spacing=args.ego_spacing,
            initial_lane=args.initial_lane,
            lanes_count=args.lanes,
            duration=args.duration,
            chunk_episodes=args.chunk_episodes,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    from trainer.oracle_process import local_oracle

    try:
        if args.oracle_url:
            with OracleClient(args.oracle_url, api_key=args.api_key, timeout=30.0) as client:
                data = build(config, args.out, client, args.fresh, args.quiet, args.workers)
        else:
            cache_dir = args.cache_dir or args.out.with_name(args.out.name + ".oracle")
            with local_oracle(cache_dir) as url, OracleClient(url, timeout=30.0) as client:
                data = build(config, args.out, client, args.fresh, args.quiet, args.workers)
    except DatasetMismatch as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (OracleRequestFailed, SurrogateError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    counts = data["label"].value_counts().to_dict()
    print(
        f"{len(data)} labeled observations from {data['episode'].nunique()} episodes in "
        f"{time.perf_counter() - start:.0f} s -> {args.out}\nlabels: {counts}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
