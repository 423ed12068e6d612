"""``python -m surrogate.distill``: refit the surrogate as LLM labels arrive, swap in the not worse.

A worker beside the oracle (never inside it: it reads the oracle's files and talks to it over
HTTP). It follows the distillation log (``<cache dir>/distill/llm-answers.jsonl``, see
:mod:`oracle_service.distill`) and, once ``--every`` new labels of the teacher (``--teacher``;
default every model in the log) have arrived since its last fit — or at least a fifth of that
many while ``GET /budget`` says the LLM budget is spent with no call in flight, since no more
come until it is raised (``--no-round-when-spent`` waits for ``--every``) — runs a **round**:

1. ``GET /backend``: which model the oracle serves (none when the chain lacks the ``surrogate``
   link or the link has no model);
2. picks the **holdout**, the newest labels that neither the serving model nor the candidate
   has seen (``--holdout``, default a fifth of the new labels; :mod:`surrogate.holdout`);
3. fits the **candidate** on the warm-start dataset (``--data``, any teacher) plus every label
   of the log but the holdout, as ``surrogate.refit`` does (the log's answer replaces the
   dataset's label of the same observation), into a new versioned file;
4. loads it as the oracle would (:mod:`oracle_service.surrogate_model`) and scores it and the
   serving model on the holdout: agreement with the teacher (coverage at the threshold beside
   it, informative). A candidate that fails to load or to predict is never swapped;
5. swaps it in (``PUT /backend`` with ``surrogate_path``, keeping the chain — adding the
   ``surrogate`` link after ``cache`` when it is missing, unless ``--no-add-to-chain`` — and the
   threshold unless ``--min-confidence`` says otherwise) only when it is **not worse**: its
   score is at least the serving model's, or, with no model served, at least the best constant
   answer's on the holdout (the share of its most common label);
6. writes the decision with both scores to ``decisions.jsonl`` and one line to stdout, then its
   state (:mod:`surrogate.distill_state`).

The log is read as the oracle writes it (:class:`oracle_service.distill.LogRecord`, the
observation as the oracle read it). A line that is no such record is skipped, never fitted on
and never fatal: their number is in the round's line (``3 bad lines skipped``), its decision
(``bad_lines``) and the state, and a warning names the first of them once a round.

Without ``--watch``: one round if enough labels have arrived, then exit. With ``--watch``: look
at the log every ``--poll`` seconds until SIGTERM or SIGINT, which end it after the current step.
An unreachable oracle is retried (said once, and again when it is back); a restart resumes from
``state.json`` without refitting on the labels its rounds used. Exit status: 0, 1 when the oracle
could not be reached (one round) or refused the keys, 2 for bad options or a state that belongs
to another log.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from typing import Any

from common.cli import add_arguments, from_args
from surrogate.distill_options import DistillOptions
from surrogate.distiller import Distiller
from surrogate.errors import SurrogateError
from surrogate.fit import require
from trainer.client import OracleClient
from trainer.errors import OracleRejected, OracleUnavailable


def build_parser() -> argparse.ArgumentParser:
    """The command line: the fields of :class:`DistillOptions`."""
    p = argparse.ArgumentParser(
        prog="python -m surrogate.distill",
        description="Refit the surrogate whenever enough new LLM labels are in the oracle's "
        "distillation log; swap it into the oracle only when it is not worse on the newest "
        "labels, which neither model has seen.",
    )
    add_arguments(p, DistillOptions)
    return p


def parse_args(argv: list[str] | None = None) -> DistillOptions:
    parser = build_parser()
    namespace = parser.parse_args(argv)
    require(parser, namespace, "--oracle-url", "--out-dir")
    if namespace.cache_dir is None and namespace.distill is None:
        parser.error("give the oracle's --cache-dir, or the log itself with --distill")
    if not namespace.admin_key:
        parser.error("the swaps need the oracle's admin key: --admin-key or $ORACLE_ADMIN_KEY")
    try:
        return from_args(DistillOptions, namespace)
    except ValueError as exc:
        parser.error(str(exc))


def watch(distiller: Distiller, poll: float, stop: threading.Event) -> None:
    """Rounds until ``stop`` is set, looking at the log every ``poll`` seconds."""
    every = distiller.options.every
    spent = (
        f", or {distiller.spent_minimum} while the budget is spent"
        if distiller.options.round_when_spent
        else ""
    )
    print(f"following {distiller.log}: a round every {every} new labels{spent}", flush=True)
    unreachable = False
    shown_pending, shown_at = -1, 0.0
    while not stop.is_set():
        try:
            decision = distiller.round()
        except OracleUnavailable as exc:
            if not unreachable:
                print(f"oracle unreachable, retrying every {poll:g} s: {exc}", flush=True)
            unreachable = True
        else:
            if unreachable:
                print("oracle reachable again", flush=True)
            unreachable = decision is not None and decision["decision"] == "unreachable"
            pending = distiller.pending_count
            if decision is None and pending != shown_pending and time.monotonic() - shown_at > 30:
                print(f"waiting: {pending} of {every} new labels", flush=True)
                shown_pending, shown_at = pending, time.monotonic()
        stop.wait(poll)
    print(f"stopped; state in {distiller.dir.state_path}", flush=True)


def main(argv: list[str] | None = None) -> int:
    options = parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    previous: dict[signal.Signals, Any] = {}
    if options.watch:
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        with OracleClient(
            str(options.oracle_url), api_key=options.api_key, admin_key=options.admin_key,
            timeout=30.0,  # [s] a swap loads the model before it answers
        ) as client:  # fmt: skip
            distiller = Distiller(options, client)
            if options.watch:
                watch(distiller, options.poll, stop)
                return 0
            try:
                decision = distiller.round()
            except OracleUnavailable as exc:
                print(f"error: the oracle is unreachable: {exc}", file=sys.stderr)
                return 1
            if decision is None:
                print(
                    f"{distiller.pending_count} new labels in {distiller.log} since the last "
                    f"fit, fewer than --every {options.every}: no round"
                )
                return 0
            return 1 if decision["decision"] == "unreachable" else 0
    except SurrogateError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OracleRejected as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    raise SystemExit(main())
