"""The distiller's test: the newest labels unseen by both models, their scores, the rule.

**Holdout.** The newest ``size`` labels of the teacher that neither model has seen:

* not the candidate's: they are left out of its training rows, and so is every other row of
  the same observation (an older label of it, a dataset row);
* not the serving model's: when the distiller fitted it, only labels past the log offset its
  training stopped at; when someone else did (``surrogate.refit``, ``surrogate.fit``), only
  labels logged after its file was made (``created`` in its metadata: it cannot have been
  fitted on a label that did not exist yet); and never an observation that its training rows
  are known to hold (for the distiller's own models, the log up to that offset; for every model,
  the warm-start dataset). A serving model of unknown age gets no holdout, so no comparison.

One label per observation (the newest), in log order.

**Score**: agreement with the teacher, the share of holdout labels that the model's top class
equals. Beside it, informative only, the coverage at a threshold (the share of holdout labels
that the model answers with at least that confidence) and its agreement there.

**Rule** (:func:`judge`): the candidate replaces the serving model when its score is not lower
(a tie swaps: the candidate has seen more labels). When no model is served, it must not score
below the best constant answer on the holdout (the share of its most common label).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from oracle_service.surrogate_model import SurrogateModel
from surrogate import features as sf
from surrogate.teacher_log import Label


@dataclass(frozen=True)
class Served:
    """The model the oracle serves, as far as the distiller can tell what it has seen."""

    model: SurrogateModel
    trained_end: int | None  # [bytes] the log offset its training stopped at (the distiller's)
    created: float | None  # [s, Unix time] when its file was made (its metadata)

    @property
    def path(self) -> str:
        return self.model.path


def unseen_by(labels: list[Label], served: Served | None, new_after: int) -> list[Label]:
    """The labels the serving model cannot have been fitted on (without ``served``: those
    after byte ``new_after``, the new ones)."""
    if served is None:
        return [label for label in labels if label.end > new_after]
    if served.trained_end is not None:
        return [label for label in labels if label.end > served.trained_end]
    if served.created is not None:
        return [label for label in labels if label.ts > served.created]
    return []


def choose_holdout(pool: list[Label], size: int, seen: set[str]) -> list[Label]:
    """The newest ``size`` labels of ``pool`` whose observation is not in ``seen``, one per
    observation, in log order."""
    if size < 1:
        raise ValueError(f"a holdout needs at least one label, got size {size}")
    chosen: dict[str, Label] = {}
    for label in reversed(pool):
        if len(chosen) == size:
            break
        if label.key not in seen and label.key not in chosen:
            chosen[label.key] = label
    return sorted(chosen.values(), key=lambda label: label.end)


@dataclass(frozen=True)
class Score:
    """A model on the holdout."""

    accuracy: float  # share of the labels its top class equals
    threshold: float  # the confidence the coverage is taken at
    coverage: float  # share of the labels it answers with at least that confidence
    covered_accuracy: float | None  # agreement on those (None: it answers none)


def score(model: SurrogateModel, holdout: list[Label], threshold: float) -> Score:
    """``model`` on ``holdout``; raises what the model raises when it cannot predict."""
    if not holdout:
        raise ValueError("cannot score a model on an empty holdout")
    batch = sf.batch_of(label.observation for label in holdout)
    actions, confidence = model.predict(batch)
    truth = np.asarray([label.action for label in holdout], dtype=np.int64)
    right = np.asarray(actions, dtype=np.int64) == truth
    covered = np.asarray(confidence) >= threshold
    return Score(
        accuracy=float(right.mean()),
        threshold=float(threshold),
        coverage=float(covered.mean()),
        covered_accuracy=float(right[covered].mean()) if covered.any() else None,
    )


def majority_floor(actions: Iterable[int]) -> float:
    """The score of the best constant answer: the share of the most common action."""
    counts = Counter(actions)
    total = sum(counts.values())
    if total == 0:
        raise ValueError("no labels to take a majority of")
    return max(counts.values()) / total


@dataclass(frozen=True)
class Verdict:
    swap: bool
    reason: str


def judge(candidate: Score, serving: Score | None, floor: float) -> Verdict:
    """The not-worse rule (see the module's docstring)."""
    if serving is None:
        if candidate.accuracy >= floor:
            return Verdict(True, f"no model served; {candidate.accuracy:.3f} >= floor {floor:.3f}")
        return Verdict(False, f"no model served, and {candidate.accuracy:.3f} < floor {floor:.3f}")
    if candidate.accuracy >= serving.accuracy:
        return Verdict(True, f"not worse: {candidate.accuracy:.3f} >= {serving.accuracy:.3f}")
    return Verdict(False, f"worse: {candidate.accuracy:.3f} < {serving.accuracy:.3f}")
