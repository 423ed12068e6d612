"""What :func:`oracle_service.surrogate_model.load` checks before a model file is served: its
metadata (feature set and version, classes, library versions, the fields the service shows)
and its pipeline (a classifier taking the metadata's columns, tried on one row). A refusal is a
:class:`~oracle_service.errors.ModelRefused` naming the mismatch; it quotes the file's
metadata only where a value is a short plain word."""

from __future__ import annotations

import platform
import re
from importlib import metadata
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator

from oracle_service.contract.schemas import ENV_NAMES, Action
from oracle_service.domain import features as F
from oracle_service.errors import ModelRefused

#: Libraries whose version must match between fitting and serving (major.minor).
CHECKED_LIBRARIES = ("scikit-learn", "imbalanced-learn", "xgboost", "numpy")

_DISTRIBUTIONS = {"sklearn": "scikit-learn", "imblearn": "imbalanced-learn", "xgboost": "xgboost"}


def library_versions(pipeline: Any = None) -> dict[str, str | None]:
    """Installed versions of the checked libraries; with ``pipeline``, of those it uses."""
    names = CHECKED_LIBRARIES if pipeline is None else ("numpy", *sorted(_used(pipeline)))
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in names:
        versions[name] = _version(name)
    return versions


def _used(estimator: Any, seen: set[str] | None = None) -> set[str]:
    """The distributions whose classes appear in a (nested) estimator."""
    seen = set() if seen is None else seen
    root = type(estimator).__module__.split(".")[0]
    if root in _DISTRIBUTIONS:
        seen.add(_DISTRIBUTIONS[root])
    children: list[Any] = []
    for attr in ("steps", "estimators", "transformers"):
        for item in getattr(estimator, attr, None) or []:
            children.append(item[1] if isinstance(item, tuple) else item)
    for attr in ("estimators_", "named_estimators_"):
        value = getattr(estimator, attr, None)
        if isinstance(value, dict):
            children.extend(value.values())
    for child in children:
        if hasattr(child, "get_params"):
            _used(child, seen)
    return seen


def _version(name: str) -> str | None:
    for dist in (name, f"{name}-cpu"):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return None


def _minor(version: str | None) -> str | None:
    return ".".join(version.split(".")[:2]) if version else None


_PLAIN = re.compile(r"[A-Za-z0-9_.+-]{1,40}")


def _shown(value: Any) -> str:
    """``value`` for a refusal message when it is a short plain word or number, else a
    placeholder: metadata is the file's content too."""
    text = str(value)
    if isinstance(value, bool | int | float | str) and _PLAIN.fullmatch(text):
        return text
    return "an unreadable value"


def check(meta: dict[str, Any], pipeline: Any, where: str) -> None:
    """Refuse (:class:`ModelRefused`) metadata or a pipeline this oracle cannot serve."""
    try:
        _check_meta(meta, where)
        _check_pipeline(meta, pipeline, where)
    except ModelRefused:
        raise
    except Exception as exc:  # metadata of the wrong shape fails in many ways
        raise ModelRefused(f"{where}: its metadata is malformed ({type(exc).__name__})") from exc


def _check_meta(meta: dict[str, Any], where: str) -> None:
    required = ("feature_set", "feature_names", "feature_version", "classes", "versions")
    missing = [key for key in (*required, "data_sha256") if key not in meta]
    if missing:
        raise ModelRefused(f"{where}: metadata lacks {missing}")
    feature_set = meta["feature_set"]
    if not isinstance(feature_set, str) or feature_set not in F.FEATURE_SETS:
        raise ModelRefused(
            f"{where}: unknown feature set {_shown(feature_set)} (this oracle knows "
            f"{', '.join(F.FEATURE_SETS)})"
        )
    if meta["feature_version"] != F.FEATURE_VERSION or list(meta["feature_names"]) != list(
        F.FEATURE_NAMES[feature_set]
    ):
        raise ModelRefused(
            f"{where}: fitted on {feature_set} features version "
            f"{_shown(meta['feature_version'])}, but this oracle computes version "
            f"{F.FEATURE_VERSION} with other columns; refit the model on this version "
            "(`python -m surrogate.fit`)"
        )
    classes = meta["classes"]
    known = {int(a) for a in Action}
    if (
        not isinstance(classes, list)
        or not classes
        or not all(type(c) is int and c in known for c in classes)
        or len(set(classes)) != len(classes)
    ):
        shown = ", ".join(_shown(c) for c in classes[:10]) if isinstance(classes, list) else ""
        raise ModelRefused(f"{where}: classes [{shown}] are not distinct action indices")
    if not isinstance(meta["versions"], dict):
        raise ModelRefused(f"{where}: its library versions are unreadable")
    _check_shown_fields(meta, where)
    installed = library_versions()
    for name in CHECKED_LIBRARIES:
        trained = meta["versions"].get(name)
        if trained is None:
            continue  # not used when the model was fitted
        if not isinstance(trained, str) or _minor(trained) != _minor(installed.get(name)):
            raise ModelRefused(
                f"{where}: fitted with {name} {_shown(trained)}, but this oracle has "
                f"{installed.get(name) or 'none'}; refit the model here or install "
                f"that version of {name}"
            )


def _check_shown_fields(meta: dict[str, Any], where: str) -> None:
    """The fields that the service shows (``GET /backend``, logs, rationales) or reads per
    request are of their type, and those shown are plain words: metadata is the file's
    content too, and a field of another shape must not fail a request later."""
    sha = meta["data_sha256"]
    if not isinstance(sha, str) or not re.fullmatch(r"sha256:[0-9a-f]{1,64}", sha):
        raise ModelRefused(f"{where}: its data_sha256 is not a sha256 digest")
    model = meta.get("model")
    if model is not None and (not isinstance(model, str) or _shown(model) != model):
        raise ModelRefused(f"{where}: its model name is not a plain word")
    envs = meta.get("envs", ["highway"])
    if not isinstance(envs, list | tuple) or not envs or not set(envs) <= set(ENV_NAMES):
        raise ModelRefused(f"{where}: its envs are not among {', '.join(ENV_NAMES)}")
    threshold = meta.get("recommended_min_confidence")
    if threshold is not None and not (type(threshold) in (int, float) and 0.0 <= threshold <= 1.0):
        raise ModelRefused(f"{where}: its recommended_min_confidence is not in [0, 1] or null")
    scores = meta.get("scores", {})
    if not isinstance(scores, dict) or not all(
        type(v) in (int, float) for k, v in scores.items() if k == "macro_f1"
    ):
        raise ModelRefused(f"{where}: its scores are unreadable")


def _check_pipeline(meta: dict[str, Any], pipeline: Any, where: str) -> None:
    """The pipeline is an estimator that takes the metadata's columns and gives one
    probability per class: checked on one row of zeros, so a file that passes cannot fail
    its first request."""
    classes, width = meta["classes"], len(meta["feature_names"])
    if not isinstance(pipeline, BaseEstimator) or not hasattr(pipeline, "predict_proba"):
        raise ModelRefused(f"{where}: the pipeline is not a classifier with probabilities")
    fitted = getattr(pipeline, "classes_", None)
    if fitted is not None and np.asarray(fitted).tolist() != list(range(len(classes))):
        raise ModelRefused(
            f"{where}: the pipeline predicts other classes than the metadata's "
            f"0..{len(classes) - 1}"
        )
    n_in = getattr(pipeline, "n_features_in_", None)
    if n_in is not None and n_in != width:
        raise ModelRefused(
            f"{where}: the pipeline takes {_shown(n_in)} features, the metadata names {width}"
        )
    try:
        proba = np.asarray(pipeline.predict_proba(np.zeros((1, width))))
    except Exception as exc:  # an unfitted or inconsistent pipeline
        raise ModelRefused(
            f"{where}: the pipeline fails to predict one row ({type(exc).__name__})"
        ) from exc
    if proba.shape != (1, len(classes)):
        raise ModelRefused(
            f"{where}: the pipeline gives {proba.shape[-1]} probabilities for "
            f"{len(classes)} classes"
        )
