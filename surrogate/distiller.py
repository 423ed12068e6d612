"""One round of the distiller (``python -m surrogate.distill``): holdout, fit, check, scores,
the decision, the swap; and the round's line.

A round's decision is one of ``swapped``, ``kept`` (worse, or the serving model cannot be
compared), ``refused`` (the fit failed, the candidate does not load or predict, or the oracle
refused the file), ``skipped`` (no label unseen by the serving model) and ``unreachable`` (the
oracle was gone at the swap: the labels stay new, so the round is run again). Every decision but
``unreachable`` uses up the labels it read. The candidate file stays only when it is swapped in.
"""

from __future__ import annotations

import contextlib
import logging
import time
import traceback
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pandas as pd

from oracle_service import surrogate_model
from oracle_service.errors import ModelRefused
from surrogate import features as sf
from surrogate import refit
from surrogate.distill_options import DistillOptions
from surrogate.distill_state import ServedModel, Workdir
from surrogate.holdout import Served, choose_holdout, judge, majority_floor, score, unseen_by
from surrogate.teacher_log import Label, check_same_log, head, read_labels
from trainer.client import OracleClient
from trainer.errors import OracleRejected, OracleUnavailable

log = logging.getLogger(__name__)

HOLDOUT_SHARE = 0.2  # of the new labels, when --holdout is not given
SPENT_SHARE = 5  # a round on a spent budget needs at least --every // SPENT_SHARE new labels


def spent_minimum(every: int, holdout: int | None = None) -> int:
    """The fewest new labels a round on a spent budget is run on: a fifth of ``every``, at
    least two, and more than ``holdout``, so that some of them train the candidate."""
    return max(2, every // SPENT_SHARE, (holdout or 0) + 1)


def budget_spent(view: dict[str, Any], refused_before: int | None = None) -> bool:
    """Whether ``GET /budget``'s ``view`` says that no LLM call can go out until the budget is
    raised, with none in flight (whose label would still come): nothing left (calls, dollars,
    or the queue held for it), or the ledger refused calls since an earlier view whose
    ``refused`` was ``refused_before`` (a dollar budget refuses a call whose worst case does
    not fit in what is left, which is rarely exactly nothing)."""
    queue = view.get("queue") or {}
    left_calls, left_usd = view.get("remaining_calls"), view.get("remaining_usd")
    refused = int(view.get("refused") or 0)
    held = (
        bool(queue.get("held_for_budget"))
        or (left_calls is not None and left_calls <= 0)
        or (left_usd is not None and left_usd <= 0.0)
        or (refused_before is not None and refused > refused_before)
    )
    return held and not view.get("reserved_calls") and not queue.get("in_flight")


class Distiller:
    """The rounds of one distiller: its options, its oracle, its directory and state."""

    def __init__(self, options: DistillOptions, client: OracleClient) -> None:
        self.options = options
        self.client = client
        self.dir = Workdir(Path(str(options.out_dir)))
        self.log = options.log_path
        self.state = self.dir.load_state()
        self.dataset = sf.load(options.data) if options.data is not None else None
        self.dataset_keys = (
            [refit.canonical(o) for o in self.dataset["observation"]]
            if self.dataset is not None
            else []
        )
        self._scanned = self.state.fitted_end  # [bytes] new labels counted up to here
        self._pending = 0  # new labels counted since the last fit
        self._refused: int | None = None  # the ledger's refusals at the last look at the budget
        self._budget_failed = False  # GET /budget failed at the last look (said once)

    @property
    def pending_count(self) -> int:
        """The new labels counted by the last :meth:`pending`."""
        return self._pending

    def pending(self) -> int:
        """The new labels of the teacher since the last fit (reading only the new bytes)."""
        check_same_log(self.log, self.state.log_head, self.state.fitted_end, self.dir.state_path)
        read = read_labels(self.log, self.options.teacher, self._scanned)
        self._scanned = read.end
        self._pending += len(read.labels)
        return self._pending

    @property
    def spent_minimum(self) -> int:
        """:func:`spent_minimum` of ``--every`` and ``--holdout``."""
        return spent_minimum(self.options.every, self.options.holdout)

    def _trigger(self, pending: int) -> str | None:
        """Why a round runs now: ``every`` (``--every`` new labels), ``spent`` (fewer, but the
        budget lets no more come: ``--round-when-spent``), or ``None``."""
        if pending >= self.options.every:
            return "every"
        if not self.options.round_when_spent or pending < self.spent_minimum:
            return None
        try:
            view = self.client.budget()
        except (OracleUnavailable, OracleRejected) as exc:  # the next look tries again
            if not self._budget_failed:
                log.warning("GET /budget failed (taken as not spent): %s", exc)
            self._budget_failed = True
            return None
        self._budget_failed = False
        refused_before, self._refused = self._refused, int(view.get("refused") or 0)
        return "spent" if budget_spent(view, refused_before) else None

    def round(self) -> dict[str, Any] | None:
        """A round when ``--every`` new labels have arrived, or (``--round-when-spent``) fewer
        while the LLM budget has nothing left: its decision; else ``None``. Raises
        :class:`OracleUnavailable` (nothing done) when the oracle cannot be asked, and
        :class:`OracleRejected` when it refuses the keys."""
        trigger = self._trigger(self.pending())
        if trigger is None:
            return None
        backend = self.client.backend()
        read = read_labels(self.log, self.options.teacher)
        labels, end = read.labels, read.end
        if read.skipped.count:  # said once a round, whatever the number of bad lines
            log.warning("%s of the distillation log %s", read.skipped, self.log)
        decision: dict[str, Any] = {
            "ts": time.time(),
            "round": self.state.rounds + 1,
            "trigger": trigger,
            "log_end": end,  # [bytes] the labels of this round end here
            "labels": len(labels),
            "bad_lines": read.skipped.count,  # lines before log_end that are no valid record
            "new": sum(label.end > self.state.fitted_end for label in labels),
            "holdout": 0,
            "holdout_ends": None,  # [bytes] where its first and last label end in the log
            "train_rows": None,
            "fit_seconds": None,
            "candidate": None,
            "candidate_score": None,
            "serving": None,
            "serving_score": None,
            "floor": None,
        }
        outcome, reason = self._decide(decision, backend, labels, end)
        decision.update(decision=outcome, reason=reason)
        self._finish(decision, end, len(labels), consume=outcome != "unreachable")
        return decision

    def _decide(
        self, d: dict[str, Any], backend: dict[str, Any], labels: list[Label], end: int
    ) -> tuple[str, str]:
        """Fill in ``d`` and say what became of the candidate, and why."""
        served, unreadable = self._served(backend)
        if unreadable:
            d["serving"] = backend.get("surrogate_path")
            return "kept", unreadable
        d["serving"] = served.path if served is not None else None
        size = self.options.holdout or max(1, round(HOLDOUT_SHARE * d["new"]))
        pool = unseen_by(labels, served, self.state.fitted_end)
        holdout = choose_holdout(pool, size, self._seen(labels, served))
        d["holdout"] = len(holdout)
        if not holdout:
            return "skipped", (
                "no new label is unseen by the serving model and the warm-start dataset: "
                "nothing to score on"
            )
        d["holdout_ends"] = [holdout[0].end, holdout[-1].end]
        version, candidate = self.dir.next_model(self.state)
        d["candidate"] = str(candidate.resolve())
        try:
            outcome, reason = self._try(d, backend, labels, holdout, served, candidate)
        except BaseException:
            self.dir.discard(candidate)
            raise
        if outcome != "swapped":
            self.dir.discard(candidate)
            return outcome, reason
        previous = self.state.serving
        self.state.serving = ServedModel(
            path=d["candidate"],
            version=version,
            trained_end=end,
            accuracy=d["candidate_score"]["accuracy"],
            round=d["round"],
        )
        if previous is not None and previous.path != d["candidate"]:
            self.dir.discard(Path(previous.path), keep_model=True)  # its rows; the file stays
        return outcome, reason

    def _try(
        self,
        d: dict[str, Any],
        backend: dict[str, Any],
        labels: list[Label],
        holdout: list[Label],
        served: Served | None,
        candidate: Path,
    ) -> tuple[str, str]:
        """Fit, check and score the candidate, and swap it in when it is not worse."""
        rows = self._training_rows(labels, holdout)
        d["train_rows"] = len(rows)
        start = time.monotonic()
        failure = self._fit(rows, candidate, d["round"])
        d["fit_seconds"] = round(time.monotonic() - start, 2)
        if failure:
            return "refused", failure
        oracle_threshold = float(backend["surrogate_min_confidence"])
        try:  # the candidate as the oracle would load it, then on the holdout
            threshold = refit.new_threshold(candidate, self.options.min_confidence)
            at = oracle_threshold if threshold is None else threshold
            candidate_score = score(surrogate_model.load(candidate), holdout, at)
        except Exception as exc:  # whatever a broken file raises, it is never swapped in
            return "refused", f"the candidate fails to load or to predict: {exc}"
        d["candidate_score"] = asdict(candidate_score)
        serving_score = None
        if served is not None:
            try:
                serving_score = score(served.model, holdout, oracle_threshold)
            except Exception as exc:  # a model the oracle serves but that fails here
                return "kept", f"the serving model fails to predict here: {exc}"
            d["serving_score"] = asdict(serving_score)
        d["floor"] = majority_floor(label.action for label in holdout)
        verdict = judge(candidate_score, serving_score, d["floor"])
        if not verdict.swap:
            return "kept", verdict.reason
        try:
            refit.swap_in(self.client, candidate, threshold, self._chain(backend))
        except OracleUnavailable as exc:
            return "unreachable", f"the oracle could not be reached for the swap: {exc}"
        except OracleRejected as exc:
            if exc.status in (401, 403):
                raise  # a wrong key: no later round could swap either
            return "refused", f"the oracle refused it: {exc.detail}"
        return "swapped", verdict.reason

    def _served(self, backend: dict[str, Any]) -> tuple[Served | None, str | None]:
        """The serving model loaded here, or ``None``; or why it cannot be compared."""
        path = backend.get("surrogate_path")
        link = backend.get("links", {}).get("surrogate", {})
        if "surrogate" not in backend["chain"] or not path or not link.get("available"):
            return None, None
        try:
            model = surrogate_model.load(path)
        except ModelRefused as exc:
            return None, f"the serving model cannot be read here to compare with: {exc}"
        ours = self.state.serving
        trained_end = ours.trained_end if ours is not None and ours.path == path else None
        created = model.meta.get("created")
        made = float(created) if isinstance(created, int | float) else None
        return Served(model, trained_end, made), None

    def _seen(self, labels: list[Label], served: Served | None) -> set[str]:
        """The observations the serving model is known to have been fitted on."""
        seen = set(self.dataset_keys)
        if served is not None and served.trained_end is not None:
            seen.update(label.key for label in labels if label.end <= served.trained_end)
        return seen

    def _training_rows(self, labels: list[Label], holdout: list[Label]) -> pd.DataFrame:
        """The dataset and the log's labels, without any row of a holdout observation."""
        held = {label.key for label in holdout}
        distilled = refit.label_rows(label.record for label in labels if label.key not in held)
        if self.dataset is None:
            return refit.merge(None, distilled)
        kept = [key not in held for key in self.dataset_keys]
        keys = [key for key, keep in zip(self.dataset_keys, kept, strict=True) if keep]
        return refit.merge(self.dataset[kept], distilled, keys)

    def _fit(self, rows: pd.DataFrame, candidate: Path, round_no: int) -> str | None:
        """Fit the candidate, with surrogate.fit's output in fits.log; why it failed, if so."""
        if rows.empty:
            return "nothing to fit: no rows outside the holdout"
        data_path = refit.write_merged(rows, candidate)
        self.dir.root.mkdir(parents=True, exist_ok=True)
        with (
            self.dir.fits_log.open("a") as log,
            contextlib.redirect_stdout(log),
            contextlib.redirect_stderr(log),
        ):
            print(f"--- round {round_no}: {candidate.name} on {len(rows)} rows", flush=True)
            try:
                code = refit.fit_model(
                    data_path,
                    candidate,
                    model=self.options.model,
                    features=self.options.features,
                    preprocessing=self.options.preprocessing,
                    seed=self.options.seed,
                )
            except Exception as exc:  # a fit that fails on these rows must not stop the worker
                traceback.print_exc()
                return f"the fit failed ({type(exc).__name__}: {exc}; see {self.dir.fits_log})"
        if code != 0 or not candidate.is_file():
            return f"the fit failed (exit status {code}; see {self.dir.fits_log})"
        return None

    def _chain(self, backend: dict[str, Any]) -> list[str] | None:
        """The chain to swap with: the oracle's (``None``), or it with the surrogate link
        added after ``cache`` when it lacks one and ``--add-to-chain`` is on."""
        chain = list(backend["chain"])
        if "surrogate" in chain or not self.options.add_to_chain:
            return None
        chain.insert(chain.index("cache") + 1 if "cache" in chain else 0, "surrogate")
        return chain

    def _finish(self, d: dict[str, Any], end: int, labels: int, consume: bool) -> None:
        """Record the decision, then the state that follows from it; print the round's line."""
        self.dir.record(d)
        state = self.state
        state.rounds += 1
        state.log = str(self.log)
        state.log_head = state.log_head or head(self.log)
        if consume:
            state.fitted_end, state.labels_fitted = end, labels
            state.bad_lines = d["bad_lines"]
            self._scanned, self._pending = end, 0
        self.dir.save_state(state)
        print(round_line(d), flush=True)


def round_line(d: dict[str, Any]) -> str:
    """One round's line: labels seen and new, the fit, both scores, the decision."""
    text = f"round {d['round']}: {d['labels']} labels, {d['new']} new, holdout {d['holdout']}"
    if d.get("trigger") == "spent":
        text += " (the budget is spent)"
    if d.get("bad_lines"):
        text += f", {d['bad_lines']} bad line{'s' if d['bad_lines'] != 1 else ''} skipped"
    if d["fit_seconds"] is not None:
        text += f"; fit {d['fit_seconds']:.1f} s on {d['train_rows']} rows"
    if d["candidate_score"] is not None:
        text += f"; candidate {d['candidate_score']['accuracy']:.3f}"
        if d["serving_score"] is not None:
            name = Path(d["serving"]).name
            text += f" vs serving {d['serving_score']['accuracy']:.3f} ({name})"
        elif d["floor"] is not None:
            text += f" vs floor {d['floor']:.3f} (no model served)"
    target = f" {Path(d['candidate']).name}" if d["decision"] == "swapped" else ""
    return f"{text} -> {d['decision']}{target}: {d['reason']}"
