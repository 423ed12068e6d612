"""``python -m trainer.study STUDY.toml``: train, evaluate and report a whole study.

    python -m trainer.study studies/thesis.toml                    # all of it, resumable
    python -m trainer.study studies/thesis.toml --parallel 2 --out runs/studies/thesis
    python -m trainer.study studies/smoke.toml --set env.highway.timesteps=300
    python -m trainer.study studies/thesis.toml --phase report     # the report of what is done

Phases, in order: ``train`` (every run of the grid, ``--parallel`` at a time; finished runs
are skipped, unfinished ones resume from their newest checkpoint; an ``rl+async`` run is its
driver, ``trainer.study.async_run``, with its own oracle and distiller), ``evaluate`` (every
finished run on held-out episodes of each setting, the committed ``[references]`` runs, and the
teacher itself as the ``llm`` reference), ``report`` (``report.md``, ``runs.csv``,
``episodes.csv``, ``figures/``). A study with a ``[choice]`` has three more between them:
``validate`` (every screening run and the reference on the choice's validation episodes),
``choose`` (the best candidate by the declared score, written once to ``choice.json``) and
``confirm`` (the chosen arm's runs on ``confirm_seeds``); its ``evaluate`` tests the chosen arm's
runs, the screening runs of ``[choice] also_test``, the references and the ``llm`` reference
only (trainer.study.choice). Run the same command
again after a crash or a stop: nothing finished is redone. Ctrl-C stops cleanly.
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

from trainer.study import confirmation, runner
from trainer.study.evaluations import Kind
from trainer.study.spec import Study, StudyError, load

PHASES = ("train", "validate", "choose", "confirm", "evaluate", "report")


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
        study = confirmation.confirmed(study, layout)  # its choice.json's, once made
        if "train" in phases:
            _phase(study, "train", "the grid's runs")
            failed += runner.train(study, layout, args.parallel, args.refresh, args.runner,
                                   args.address)  # fmt: skip
        if study.choice is not None:
            study, more = _choice_phases(study, layout, phases, args)
            failed += more
        if "evaluate" in phases:
            _phase(study, "evaluate", "the test episodes")
            kind: Kind | None = "test" if study.choice is not None else None
            failed += runner.evaluate(study, layout, args.parallel, args.refresh, kind)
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


def _phase(study: Study, name: str, what: str) -> None:
    """A phase's first line, for a study with a choice (its phases are more than the steps)."""
    if study.choice is not None:
        print(f"\n== {study.name}: {name} ({what}) ==", flush=True)


def _choice_phases(
    study: Study, layout: runner.Layout, phases: tuple[str, ...], args: argparse.Namespace
) -> tuple[Study, list[str]]:
    """validate, choose, confirm: the study with its choice once made, and the failed jobs."""
    failed: list[str] = []
    spec = study.choice
    if spec is None:
        return study, failed
    if "validate" in phases:
        _phase(study, "validate", "the screening runs on the validation episodes")
        failed += runner.evaluate(study, layout, args.parallel, args.refresh, "validation")
    if "choose" in phases:
        _phase(study, "choose", f"the best of {', '.join(spec.among)} by {spec.score}")
        confirmation.choose(study, layout)
        study = confirmation.confirmed(study, layout)
    if "confirm" in phases:
        _phase(study, "confirm", "the chosen arm's runs on the confirmation seeds")
        if study.chosen is None:
            print("confirm: nothing yet, the choice is not made", flush=True)
        else:
            failed += runner.train(study, layout, args.parallel, args.refresh, args.runner,
                                   args.address)  # fmt: skip
    return study, failed


if __name__ == "__main__":
    sys.exit(main())
