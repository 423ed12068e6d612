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
from dataclasses import dataclass, field
from pathlib import Path

from common.cli import add_arguments, from_args, option
from surrogate.errors import DatasetMismatch, SurrogateError
from surrogate.labeling import COLUMNS, JOB_ITEMS, Parts, build, label_chunk
from surrogate.simulation import POLICIES, DatasetConfig, simulate_chunk
from trainer.client import OracleClient
from trainer.errors import OracleRequestFailed

__all__ = [
    "COLUMNS", "JOB_ITEMS", "POLICIES", "DatasetConfig", "DatasetOptions", "Parts", "build",
    "build_parser", "label_chunk", "main", "parse_args", "simulate_chunk",
]  # fmt: skip


@dataclass(frozen=True)
class DatasetOptions:
    """The options of ``python -m surrogate.dataset`` that do not change the data."""

    out: Path = Path("data/labels.parquet")  # the Parquet file to write (parts beside it)
    oracle_url: str | None = field(
        default=None,
        metadata=option(
            "a running oracle to label with",
            show=lambda _: "start a local one with the heuristic driver",
        ),
    )
    api_key: str | None = field(
        default=None, metadata=option("the oracle's API key", env="ORACLE_API_KEY")
    )
    cache_dir: Path | None = field(
        default=None, metadata=option("of the local oracle", show=lambda _: "<out>.oracle")
    )
    workers: int = field(
        default_factory=lambda: os.cpu_count() or 1,
        metadata=option("simulation processes", show=lambda n: f"the number of CPUs, {n}"),
    )
    fresh: bool = False  # discard the parts of an earlier run
    quiet: bool = False  # no progress bar


def build_parser() -> argparse.ArgumentParser:
    """The command line: the fields of :class:`DatasetOptions` and :class:`DatasetConfig`."""
    p = argparse.ArgumentParser(
        prog="python -m surrogate.dataset",
        description="Simulate highway episodes with the thesis's knobs drawn at random, label "
        "every observation through the oracle's /label jobs, save Parquet (resumable).",
    )
    add_arguments(p, DatasetOptions)
    add_arguments(p, DatasetConfig)
    return p


def parse_args(argv: list[str] | None = None) -> tuple[DatasetConfig, DatasetOptions]:
    """The data's settings and the run's options; ``ValueError`` names a bad setting."""
    namespace = build_parser().parse_args(argv)
    return from_args(DatasetConfig, namespace), from_args(DatasetOptions, namespace)


def main(argv: list[str] | None = None) -> int:
    try:
        config, args = parse_args(argv)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)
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
