"""``python -m trainer.study STUDY.toml``: train, evaluate and report a whole study.

    python -m trainer.study studies/thesis.toml                    # all of it, resumable
    python -m trainer.study studies/thesis.toml --parallel 2 --out runs/studies/thesis
    python -m trainer.study studies/smoke.toml --set env.highway.timesteps=300
    python -m trainer.study studies/thesis.toml --phase report     # the report of what is done

Phases, in order: ``train`` (every run of the grid, ``--parallel`` at a time; finished runs
are skipped, unfinished ones resume from their newest checkpoint; an ``rl+async`` run is its
driver, ``trainer.study.async_run``, with its own oracle and distiller), ``evaluate`` (every
finished run on held-out episodes of each setting, and the teacher itself as the ``llm``
reference), ``report`` (``report.md``, ``runs.csv``, ``episodes.csv``, ``figures/``). Run the
same command again after a crash or a stop: nothing finished is redone. Ctrl-C stops cleanly.
``--runner ray`` trains the runs as Ray Tune trials instead (``trainer.sweep.jobs``: a run whose
process dies is retried from its checkpoint; ``--address auto`` joins a running cluster); the
evaluations always run here.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
from pathlib import Path

from trainer.study import runner
from trainer.study.spec import StudyError, load

PHASES = ("train", "evaluate", "report")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m trainer.study",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("study", type=Path, help="the study's TOML file (see studies/)")
    parser.add_argument(
        "--out", type=Path, default=None, help="study directory (default: runs/studies/<name>)"
    )
    parser.add_argument(
        "--parallel",
        type=int,
        default=os.cpu_count() or 1,
        help="runs trained (and evaluated) at a time (default: the CPUs, %(default)s)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key of the study file (TOML value), e.g. env.highway.timesteps=300",
    )
    parser.add_argument(
        "--phase",
        choices=(*PHASES, "all"),
        default="all",
        help="run one phase only (default: all, in order)",
    )
    parser.add_argument("--refresh", type=float, default=30.0, help="[s] between progress lines")
    parser.add_argument(
        "--runner",
        choices=("local", "ray"),
        default="local",
        help="where the training runs run: local processes (trainer.launch's scheduler), or "
        "Ray Tune trials (trainer.sweep; the sweep extra), retried from their checkpoints",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="with --runner ray: join this Ray cluster ('auto': the one started here with "
        "`ray start`; every trial runs on this host, beside the study's oracles); default: "
        "start a local one",
    )
    parser.add_argument(
        "--export",
        type=Path,
        default=None,
        metavar="DIR",
        help="after the report, copy it, its figures and the finished highway runs' "
        "model.zip and config.json (models/<study>/<run>/) into DIR (RESULTS.md uses results/)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", stream=sys.stderr)
    logging.getLogger("httpx").setLevel(logging.WARNING)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    if args.parallel < 1:
        print("error: --parallel must be >= 1", file=sys.stderr)
        return 2
    if args.address is not None and args.runner != "ray":
        print("error: --address is for --runner ray", file=sys.stderr)
        return 2
    if args.runner == "ray":
        from trainer.sweep.tune_run import import_tune

        try:
            import_tune()
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    try:
        study = load(args.study, args.overrides)
    except StudyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    layout = runner.Layout(args.out or Path("runs") / "studies" / study.name)
    layout.out.mkdir(parents=True, exist_ok=True)
    (layout.out / "study.json").write_text(
        json.dumps({"file": str(args.study), "overrides": args.overrides, **study.source},
                   indent=2, default=str)
    )  # fmt: skip
    phases = PHASES if args.phase == "all" else (args.phase,)
    failed: list[str] = []
    try:
        if "train" in phases:
            failed += runner.train(study, layout, args.parallel, args.refresh, args.runner,
                                   args.address)  # fmt: skip
        if "evaluate" in phases:
            failed += runner.evaluate(study, layout, args.parallel, args.refresh)
        if "report" in phases:
            from trainer.study.report import write_report

            written = write_report(study, layout)
            if args.export is not None:
                from trainer.study.export import export

                written += export(study, layout, args.export)
            print("\nwrote:")
            for path in written:
                print(f"  {path}")
    except KeyboardInterrupt:
        print("\nstopped; run the same command again to continue", file=sys.stderr)
        return 130
    except StudyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if failed:
        print(f"\n{len(failed)} job(s) failed: {', '.join(failed)}; rerun to retry them")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
