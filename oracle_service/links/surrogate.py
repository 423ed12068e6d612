"""The ``surrogate`` link: a classifier distilled from the teacher's labels, the cheap tier.

It answers when the top class probability reaches the request's ``surrogate_min_confidence``
and passes otherwise ("low confidence"), and it passes on envs its data did not cover. A pass
for low confidence carries the answer it would have given (``Pass.tentative``): when every later
link passes as well (the LLM's budget spent, say), the chain answers with it, flagged
``fallback``, instead of failing the request. Its answers are not the teacher's, so they are
not cached (a later LLM answer for the same prompt would otherwise be shadowed).

The model comes from ``ORACLE_SURROGATE_PATH`` at start or from ``PUT /backend`` with
``surrogate_path`` at run time (:meth:`SurrogateLink.load`, then one reference swap: requests in
flight finish on the model they started with). A file the oracle refuses (see
:mod:`oracle_service.surrogate_model`) leaves the link as it was and says why.

numpy, scikit-learn and skops (and XGBoost and imbalanced-learn where installed) are imported
by :func:`import_libraries`: at start when the chain names the surrogate, else on the first load,
so an oracle without a surrogate starts without them. They are never imported on a thread beside
a busy event loop: an import makes thousands of small file-system calls, each of which gives up
the GIL and waits for it again behind the loop (measured: 7 s alone, 4 minutes beside a spinning
thread), so :meth:`SurrogateLink.load_off_loop` (``PUT /backend``, the replicas' shared chain) runs
the first import on the event loop itself, once (seconds during which requests wait), and only
the file's load on a thread. Loading a file never runs code from
it (skops with a list of trusted types; see :mod:`oracle_service.surrogate_model`), and a
refusal never quotes it.
"""

from __future__ import annotations

import asyncio
import importlib
import logging
import math
import time
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any

from oracle_service.contract.schemas import Action, LinkStatus
from oracle_service.errors import ModelRefused
from oracle_service.links.base import Answer, Link, Pass, Query, StackedAnswers

if TYPE_CHECKING:
    from oracle_service.domain.stacked import Stacked
    from oracle_service.surrogate_model import SurrogateModel

log = logging.getLogger(__name__)

NO_MODEL = (
    "no surrogate model loaded (set ORACLE_SURROGATE_PATH, or PUT /backend with surrogate_path; "
    "make one with `python -m surrogate.fit`)"
)


#: Swaps of the served model this process remembers (``GET /backend/swaps``), the oldest dropped.
SWAPS_KEPT = 100

_tried = False  # set once import_libraries() has tried (a failure is not tried again)
_ACTIONS = tuple(Action)  # by index: a tuple lookup, not an enum call per answer


def import_libraries() -> float:
    """Import what loading a model needs, in the calling thread: the seconds it took (0.0 when
    tried before, or when it cannot be done: the load then says why, as a refusal). Tried once
    a process: a library that failed to import is not retried on the event loop at every
    ``PUT /backend`` (install it and restart the oracle)."""
    global _tried
    if _tried:
        return 0.0
    _tried = True
    started = time.perf_counter()
    try:
        from oracle_service.surrogate_model import skops_io, trusted_types

        skops_io()
        for name in sorted({t.rsplit(".", 1)[0] for t in trusted_types()}):
            importlib.import_module(name)  # XGBoost, imbalanced-learn where installed
    except Exception as exc:  # not installed, or broken (XGBoost without its runtime, ...)
        log.warning("the surrogate's libraries could not all be imported: %s", exc)
        return 0.0
    seconds = time.perf_counter() - started
    log.info("imported the surrogate's libraries in %.2f s", seconds)
    return seconds


class SurrogateLink(Link):
    name = "surrogate"
    teacher = False
    reads = "observation"  # the features come from it

    def __init__(self, max_unpacked_bytes: int | None = None) -> None:
        self._model: SurrogateModel | None = None
        self._error: str | None = None
        self.max_unpacked_bytes = max_unpacked_bytes  # [bytes] None: the model file's default
        #: every model this link served, oldest first: when, which, and the scores its file holds
        self.swaps: deque[dict[str, Any]] = deque(maxlen=SWAPS_KEPT)

    @property
    def model(self) -> str:
        current = self._model
        return f"surrogate:{current.model_id}" if current is not None else "surrogate"

    @property
    def current(self) -> SurrogateModel | None:
        return self._model

    @property
    def available(self) -> bool:
        return self._model is not None

    def status(self) -> LinkStatus:
        current = self._model
        if current is None:
            return LinkStatus(available=False, detail=self._error or NO_MODEL)
        meta = current.meta
        from oracle_service.surrogate_model import shown_name

        detail = (
            f"{current.model_id} from {shown_name(current.path)} "
            f"({current.size_bytes / 1e6:.1f} MB, loaded in {current.load_seconds:.2f} s); "
            "held-out macro-F1 "
            f"{meta.get('scores', {}).get('macro_f1', float('nan')):.3f}; "
            f"recommended threshold {meta.get('recommended_min_confidence')}"
        )
        if self._error:
            detail += f"; last load refused: {self._error}"
        return LinkStatus(available=True, detail=detail)

    async def load_off_loop(self, path: Path | str) -> SurrogateModel:
        """:meth:`load` from the event loop: the libraries imported on the loop (once), the file
        read on a thread, so that requests go on meanwhile."""
        import_libraries()
        return await asyncio.to_thread(self.load, path)

    def load(self, path: Path | str) -> SurrogateModel:
        """Load and check ``path``, then swap it in. Raises ``ModelRefused`` (the link keeps
        its current model) when the file is not one this oracle can serve."""
        try:
            from oracle_service.surrogate_model import MAX_UNPACKED_BYTES, load
        except ImportError as exc:
            self._error = (
                f"the surrogate needs numpy, scikit-learn and skops ({exc}); install the "
                "`serve` extra"
            )
            raise ModelRefused(self._error) from exc
        try:
            model = load(path, self.max_unpacked_bytes or MAX_UNPACKED_BYTES)
        except ModelRefused as exc:
            self._error = str(exc)
            log.error("surrogate model %s refused: %s", path, exc)
            raise
        log.info(  # the log is the operator's: the whole path
            "surrogate model %s loaded from %s in %.2f s", model.model_id, path, model.load_seconds
        )
        self._model, self._error = model, None
        self.swaps.append(_swap(model))
        return model

    async def answer(self, query: Query) -> Answer | Pass:
        return (await self.answer_many([query]))[0]

    async def answer_many(self, queries: list[Query]) -> list[Answer | Pass]:
        model = self._model  # read once: a swap mid-batch does not mix two models
        if model is None:
            return [Pass(reason="unavailable", detail=self._error or NO_MODEL)] * len(queries)
        from oracle_service.domain.stacked import Stacked

        envs = model.envs
        covered = [q for q in queries if q.env in envs]
        if not covered:
            return [_not_covered(q) for q in queries]
        # The batch the chain was handed stacked (the batch route's reader stacks it), else
        # stacked here, where the batch's unsafe analysis finds it again (Query.derive_unsafe).
        stack = Stacked.gather([q.source for q in covered])
        if stack is None:
            stack = Stacked.of([q.observation for q in covered])
            for k, query in enumerate(covered):
                query.source = (stack, k)
        batch = stack.batch
        actions, confidences, margins = model.predict_with_margin(batch)
        results: list[Answer | Pass] = [  # of the covered queries, in order
            _result(action, confidence, margin, query.surrogate_min_confidence)
            for query, action, confidence, margin in zip(
                covered, actions.tolist(), confidences.tolist(), margins.tolist(), strict=True
            )
        ]
        if len(covered) == len(queries):
            return results
        by_query = {id(q): result for q, result in zip(covered, results, strict=True)}
        return [by_query[id(q)] if id(q) in by_query else _not_covered(q) for q in queries]

    def answer_stacked(self, stack: Stacked, threshold: float) -> StackedAnswers | None:
        """:meth:`answer_many` of the whole batch, the answers that reach ``threshold`` kept
        as arrays (one prediction, no query, no :class:`Answer` for them)."""
        model = self._model  # read once, as answer_many does
        if model is None:
            return None
        import numpy as np

        envs = model.envs
        covered = [k for k, env in enumerate(stack.envs) if env in envs]
        if not covered:
            return None
        part = stack if len(covered) == len(stack) else stack.take(covered)
        actions, confidences, margins = model.predict_with_margin(part.batch)
        sure = confidences >= threshold
        taken = np.flatnonzero(sure)
        rest: list[int] = []
        results: list[Answer | Pass] = []
        if len(taken) < len(stack):  # the others in order: below the threshold, or no env
            unsure = {covered[j]: j for j in np.flatnonzero(~sure).tolist()}
            known = set(covered)
            for k, env in enumerate(stack.envs):
                j = unsure.get(k)
                if j is not None:
                    rest.append(k)
                    results.append(
                        _result(
                            int(actions[j]), float(confidences[j]), float(margins[j]), threshold
                        )
                    )
                elif k not in known:
                    rest.append(k)
                    results.append(_not_covered_env(env))
        index = np.asarray(covered, dtype=np.intp)[taken]
        return StackedAnswers(
            index, actions[taken], confidences[taken], margins[taken], rest, results
        )


def _result(action: int, confidence: float, margin: float, threshold: float) -> Answer | Pass:
    """The surrogate's answer, or below ``threshold`` its pass with the answer as tentative."""
    guess = Answer(action=_ACTIONS[action], confidence=confidence, margin=margin)
    if confidence >= threshold:
        return guess
    return Pass(
        reason="low_confidence", detail=f"p={confidence:.2f} < {threshold:.2f}", tentative=guess
    )


def _not_covered(query: Query) -> Pass:
    return _not_covered_env(query.env)


def _not_covered_env(env: str) -> Pass:
    return Pass(reason="env", detail=f"{env} is not in the surrogate's data")


def _swap(model: SurrogateModel) -> dict[str, Any]:
    """What :attr:`SurrogateLink.swaps` keeps of a model it started serving (not the model)."""
    from oracle_service.surrogate_model import shown_name

    meta = model.meta
    scores = meta.get("scores")
    named = scores.items() if isinstance(scores, dict) else ()
    rows = meta.get("train_rows")
    return {
        "at": time.time(),
        "model_id": model.model_id,
        "file": shown_name(model.path),
        "scores": {str(k): v for k, v in ((k, _number(v)) for k, v in named) if v is not None},
        "recommended_min_confidence": _number(meta.get("recommended_min_confidence")),
        "train_rows": rows if isinstance(rows, int) and not isinstance(rows, bool) else None,
        "size_bytes": model.size_bytes,
        "load_seconds": model.load_seconds,
    }


def _number(value: Any) -> float | None:
    """A model file's figure as a finite float, or None (JSON has no NaN)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None
