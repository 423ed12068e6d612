"""Fitting and scoring: the held-out splits, one fit of one pipeline, its scores.

Two held-out sets:

* ``episodes`` — a fifth of the episodes, drawn at random (no episode on both sides);
* ``density`` — every episode whose traffic density lies in a range (by default the densest
  fifth of the range in the data), fitted on the others: does it generalize to heavier traffic
  than it saw?

A :class:`Fit` keeps the held-out probabilities beside the scores, for the coverage table
(:mod:`surrogate.coverage`), the plots (:mod:`surrogate.plots`) and the report
(:mod:`surrogate.report`); this module only computes numbers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from sklearn.metrics import accuracy_score, balanced_accuracy_score, f1_score, recall_score
from sklearn.model_selection import GroupShuffleSplit

from oracle_service.contract.schemas import Action
from surrogate.pipeline import SCENE, THESIS, Preprocessing, build_pipeline, encode

ACTIONS = [a.name for a in Action]
PRESETS = {"thesis": THESIS, "scene": SCENE}


@dataclass
class Split:
    name: str
    train: np.ndarray  # row indices
    test: np.ndarray
    note: str


@dataclass
class Fit:
    features: str
    preprocessing: str
    model: str
    split: str
    scores: dict[str, Any]
    seconds: float
    proba: np.ndarray  # held-out class probabilities
    y_true: np.ndarray  # held-out teacher labels
    classes: list[int] = field(default_factory=list)
    pipeline: Any = None
    fitted: np.ndarray | None = None  # the rows fitted on (an SVC's subsample of the split's)


def make_splits(
    frame: pd.DataFrame, test_size: float, density: tuple[float, float] | None, seed: int
) -> list[Split]:
    groups = frame["episode"].to_numpy()
    splitter = GroupShuffleSplit(n_splits=1, test_size=test_size, random_state=seed)
    train, test = next(splitter.split(np.zeros(len(frame)), groups=groups))
    splits = [
        Split(
            "episodes",
            train,
            test,
            f"{len(np.unique(groups[test]))} of {len(np.unique(groups))} episodes held out",
        )
    ]
    dens = frame["vehicles_density"].to_numpy()
    if density is None:
        low, high = float(dens.min()), float(dens.max())
        density = (low + 0.8 * (high - low), high)
    inside = (dens >= density[0]) & (dens <= density[1])
    if inside.any() and (~inside).any():
        splits.append(
            Split(
                "density",
                np.flatnonzero(~inside),
                np.flatnonzero(inside),
                f"trained on density outside [{density[0]:.2f}, {density[1]:.2f}], "
                f"tested inside ({int(inside.sum())} rows)",
            )
        )
    return splits


def scores(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, Any]:
    labels = list(range(len(ACTIONS)))
    recall = recall_score(y_true, y_pred, labels=labels, average=None, zero_division=0)
    present = [a for a in labels if (y_true == a).any()]
    return {
        "accuracy": float(accuracy_score(y_true, y_pred)),
        "macro_f1": float(
            f1_score(y_true, y_pred, labels=present, average="macro", zero_division=0)
        ),
        "balanced_accuracy": float(balanced_accuracy_score(y_true, y_pred)),
        "recall": {ACTIONS[a]: float(recall[a]) for a in labels},
        "support": {ACTIONS[a]: int((y_true == a).sum()) for a in labels},
    }


@dataclass(frozen=True)
class FitSpec:
    """What one fit is: the feature set, the preprocessing preset (a name in ``presets``), the
    model, and how to fit it."""

    features: str
    preset: str
    model: str
    seed: int
    n_jobs: int
    svc_max_rows: int  # [rows] an SVC fits on a random subsample of at most this many
    presets: dict[str, Preprocessing] = field(default_factory=lambda: dict(PRESETS))


def fit_pipeline(
    X: np.ndarray, y: np.ndarray, train: np.ndarray, spec: FitSpec
) -> tuple[Any, list[int], np.ndarray]:
    """The pipeline fitted on the rows ``train`` of ``X``, its classes, and the rows it was
    fitted on: all of ``train``, or for an SVC over ``spec.svc_max_rows`` a random subsample."""
    seed, preset = spec.seed, spec.presets[spec.preset]
    if spec.model == "svc" and len(train) > spec.svc_max_rows:  # SVC fits in O(n²): a
        rng = np.random.default_rng(seed)  # stratified-enough random subsample keeps it short
        train = np.sort(rng.choice(train, spec.svc_max_rows, replace=False))
    y_enc, classes = encode(y[train])
    pipeline = build_pipeline(spec.model, spec.features, preset, seed=seed, n_jobs=spec.n_jobs)
    if "resample" in pipeline.named_steps and preset.resample == "smote":
        smallest = int(np.bincount(y_enc).min())
        if smallest < 2:  # SMOTE interpolates between two samples of a class at least
            from imblearn.over_sampling import RandomOverSampler

            pipeline.set_params(resample=RandomOverSampler(random_state=seed))
        else:
            pipeline.set_params(resample__k_neighbors=min(5, smallest - 1))
    pipeline.fit(X[train], y_enc)
    return pipeline, classes, train


def fit_one(X: np.ndarray, y: np.ndarray, split: Split, spec: FitSpec) -> Fit:
    """:func:`fit_pipeline` on ``split``'s training rows, scored on its test rows."""
    start = time.perf_counter()
    pipeline, classes, fitted = fit_pipeline(X, y, split.train, spec)
    proba = pipeline.predict_proba(X[split.test])
    y_pred = np.asarray(classes)[np.argmax(proba, axis=1)]
    result = scores(y[split.test], y_pred)
    if "pca" in pipeline.named_steps:
        result["pca_components"] = int(pipeline.named_steps["pca"].n_components_)
        result["pca_variance"] = float(pipeline.named_steps["pca"].explained_variance_ratio_.sum())
    return Fit(
        features=spec.features,
        preprocessing=spec.preset,
        model=spec.model,
        split=split.name,
        scores=result,
        seconds=time.perf_counter() - start,
        pipeline=pipeline,
        proba=proba,
        y_true=y[split.test],
        classes=classes,
        fitted=fitted,
    )
