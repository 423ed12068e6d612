"""The served prediction of the XGBoost pipelines ``surrogate.fit`` makes, without the wrappers'
per-call work: a second way to compute what :meth:`SurrogateModel.predict_proba
<oracle_service.surrogate_model.SurrogateModel.predict_proba>` computes step by step."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def fast_proba(pipeline: Any) -> Callable[[np.ndarray], np.ndarray] | None:
    """:meth:`predict_proba` for the pipelines ``surrogate.fit`` makes with XGBoost (its
    transforms, ``VarianceThreshold``, then ``XGBClassifier`` on ``multi:softprob``), the
    same numbers without the wrappers' work on every call (scikit-learn's input checks and
    output configuration, XGBoost's configuration context and its estimator's checks: a
    fifth of a 256-row prediction, measured): the selector's columns taken by index, the
    booster asked as ``XGBClassifier.predict_proba`` asks it. None for any other pipeline
    (it then runs step by step); tests/surrogate/test_fast_proba.py holds the two equal."""
    steps = getattr(pipeline, "steps", None)
    if not steps:
        return None
    model = steps[-1][1]
    kind = type(model)
    if (kind.__module__, kind.__name__) != ("xgboost.sklearn", "XGBClassifier"):
        return None
    try:
        if model.objective != "multi:softprob" or not model._can_use_inplace_predict():
            return None
        booster = model.get_booster()
        iterations = model._get_iteration_range(None)
        missing, classes = model.missing, int(model.n_classes_)
    except (AttributeError, TypeError, ValueError):  # another XGBoost: the standard way
        return None
    transforms: list[Callable[[np.ndarray], np.ndarray]] = []
    for _, step in steps[:-1]:
        if step is None or step == "passthrough" or hasattr(step, "fit_resample"):
            continue
        kind = type(step)
        if (kind.__module__, kind.__name__) == (
            "sklearn.feature_selection._variance_threshold",
            "VarianceThreshold",
        ):
            transforms.append(_columns(step))
        else:
            transforms.append(step.transform)

    def proba(X: np.ndarray) -> np.ndarray:
        for transform in transforms:
            X = transform(X)
        predicted = booster.inplace_predict(
            data=X,
            iteration_range=iterations,
            predict_type="value",
            missing=missing,
            validate_features=True,
        )
        if predicted.ndim != 2 or predicted.shape[1] != classes:  # pragma: no cover
            raise ValueError(f"XGBoost answered {predicted.shape} for {classes} classes")
        return predicted

    return proba


def _columns(selector: Any) -> Callable[[np.ndarray], np.ndarray]:
    """A fitted selector's ``transform`` on a finite float array of its width: its columns,
    by index (what ``SelectorMixin.transform`` returns there, without its checks); any other
    array takes the selector's own ``transform`` (which says what is wrong with it)."""
    keep = selector.get_support(indices=True)
    width = int(selector.n_features_in_)

    def take(X: np.ndarray) -> np.ndarray:
        if type(X) is np.ndarray and X.ndim == 2 and X.shape[1] == width and X.dtype == np.float64:
            return X[:, keep]
        return selector.transform(X)

    return take
