"""The surrogate model file: a fitted pipeline plus the metadata that says what it may answer.

A model file is a joblib dump of ``{"format": 1, "pipeline": …, "meta": {…}}``. ``meta`` holds
the feature set and the exact feature names it was fitted on (with
:data:`oracle_service.features.FEATURE_VERSION`), the classes as action indices, the library
versions it was fitted with, the envs its data came from, the sha256 of its training data, and
its held-out scores. :func:`load` refuses a file — with a message naming the mismatch — when any
of that disagrees with this oracle (another feature definition, another scikit-learn, …), since
unpickling across versions can silently change predictions.

The pipeline's last step predicts encoded classes ``0..k-1``; ``meta["classes"][j]`` is the action
of column ``j`` of ``predict_proba``. Only scikit-learn, imbalanced-learn and xgboost objects and
:class:`LaneOneHot` (below) appear in a pipeline, so loading needs no code from ``surrogate/``.

Imported only when a surrogate is used: it needs numpy and scikit-learn.
"""

from __future__ import annotations

import hashlib
import platform
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import joblib
import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin

from oracle_service import features as F
from oracle_service.errors import ModelRefused
from oracle_service.schemas import Action

__all__ = ["LaneOneHot", "ModelRefused", "SurrogateModel", "load", "save"]

FORMAT = 1
#: Libraries whose version must match between fitting and serving (major.minor).
CHECKED_LIBRARIES = ("scikit-learn", "imbalanced-learn", "xgboost", "numpy")


class LaneOneHot(TransformerMixin, BaseEstimator):
    """Replace column ``column`` (a lateral position or a lane index) by the one-hot lane id:
    ``lane = clip(floor(x / divisor + 0.5), 0, lanes - 1)``. Stateless."""

    def __init__(self, column: int = 0, divisor: float = 1.0, lanes: int = 4) -> None:
        self.column = column
        self.divisor = divisor
        self.lanes = lanes

    def fit(self, X: Any, y: Any = None) -> LaneOneHot:
        self.n_features_in_ = np.asarray(X).shape[1]
        return self

    def transform(self, X: Any) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        lane = np.clip(np.floor(X[:, self.column] / self.divisor + 0.5), 0, self.lanes - 1)
        onehot = (lane[:, None] == np.arange(self.lanes)[None, :]).astype(np.float64)
        return np.hstack([np.delete(X, self.column, axis=1), onehot])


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


def data_hash(observations: list[str], labels: list[int]) -> str:
    """sha256 over the training rows (observation JSON and label), in order."""
    digest = hashlib.sha256()
    for obs, label in zip(observations, labels, strict=True):
        digest.update(obs.encode())
        digest.update(b"\x00%d\n" % int(label))
    return "sha256:" + digest.hexdigest()


def save(path: Path, pipeline: Any, meta: dict[str, Any]) -> Path:
    """Write a model file (atomically) with the metadata :func:`load` checks."""
    feature_set = meta["feature_set"]
    full = {
        "feature_set": feature_set,
        "feature_names": list(F.FEATURE_NAMES[feature_set]),
        "feature_version": F.FEATURE_VERSION,
        "versions": library_versions(pipeline),
        "created": time.time(),
        **meta,
    }
    _check(full, pipeline, str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    joblib.dump({"format": FORMAT, "pipeline": pipeline, "meta": full}, tmp, compress=3)
    tmp.replace(path)
    return path


@dataclass(frozen=True)
class SurrogateModel:
    """A loaded, checked model: ``predict(batch)`` → actions and their probabilities."""

    pipeline: Any
    meta: dict[str, Any]
    path: str
    load_seconds: float
    size_bytes: int

    @property
    def feature_set(self) -> str:
        return str(self.meta["feature_set"])

    @property
    def envs(self) -> tuple[str, ...]:
        return tuple(self.meta.get("envs", ("highway",)))

    @property
    def model_id(self) -> str:
        """Short identity for logs and rationales: the kind of model and its data hash."""
        return f"{self.meta.get('model', '?')}/{self.feature_set}@{self.meta['data_sha256'][7:15]}"

    def predict(self, batch: F.Batch) -> tuple[np.ndarray, np.ndarray]:
        X = F.features(batch, self.feature_set)
        proba = self.pipeline.predict_proba(X)
        best = np.argmax(proba, axis=1)
        classes = np.asarray(self.meta["classes"], dtype=np.int64)
        return classes[best], proba[np.arange(len(best)), best]


def load(path: Path | str) -> SurrogateModel:
    """Load and check a model file, or raise :class:`ModelRefused` saying why not."""
    start = time.perf_counter()
    path = Path(path)
    try:
        exists = path.is_file()
    except OSError as exc:  # a name too long for the file system, a permission error, ...
        raise ModelRefused(f"the surrogate model path cannot be used: {exc}") from exc
    if not exists:
        raise ModelRefused(f"no surrogate model file at {path}")
    try:
        payload = joblib.load(path)
    except Exception as exc:  # unpickling errors come in every type
        raise ModelRefused(
            f"{path} could not be loaded as a surrogate model: {type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelRefused(
            f"{path} is not a surrogate model file of format {FORMAT} "
            "(make one with `python -m surrogate.fit`)"
        )
    meta, pipeline = payload.get("meta"), payload.get("pipeline")
    if not isinstance(meta, dict) or pipeline is None:
        raise ModelRefused(f"{path} lacks its pipeline or its metadata")
    _check(meta, pipeline, str(path))
    _single_threaded(pipeline)
    return SurrogateModel(
        pipeline=pipeline,
        meta=meta,
        path=str(path),
        load_seconds=time.perf_counter() - start,
        size_bytes=path.stat().st_size,
    )


def _single_threaded(estimator: Any) -> None:
    """Predict on the calling thread: a server worker owns one core, and thread pools that
    wait for busy cores made a 256-row prediction 4x slower here."""
    params = estimator.get_params() if hasattr(estimator, "get_params") else {}
    changes = {key: 1 for key in params if key == "n_jobs" or key.endswith("__n_jobs")}
    if changes:
        estimator.set_params(**changes)


def _check(meta: dict[str, Any], pipeline: Any, where: str) -> None:
    required = ("feature_set", "feature_names", "feature_version", "classes", "versions")
    missing = [key for key in (*required, "data_sha256") if key not in meta]
    if missing:
        raise ModelRefused(f"{where}: metadata lacks {missing}")
    feature_set = meta["feature_set"]
    if feature_set not in F.FEATURE_SETS:
        raise ModelRefused(
            f"{where}: unknown feature set {feature_set!r} (this oracle knows "
            f"{', '.join(F.FEATURE_SETS)})"
        )
    if meta["feature_version"] != F.FEATURE_VERSION or list(meta["feature_names"]) != list(
        F.FEATURE_NAMES[feature_set]
    ):
        raise ModelRefused(
            f"{where}: fitted on {feature_set!r} features version {meta['feature_version']}, "
            f"but this oracle computes version {F.FEATURE_VERSION} with other columns; "
            "refit the model on this version (`python -m surrogate.fit`)"
        )
    classes = list(meta["classes"])
    known = {int(a) for a in Action}
    if not classes or len(set(classes)) != len(classes) or not set(classes) <= known:
        raise ModelRefused(f"{where}: classes {classes} are not distinct action indices")
    fitted = getattr(pipeline, "classes_", None)
    if fitted is not None and list(np.asarray(fitted)) != list(range(len(classes))):
        raise ModelRefused(
            f"{where}: the pipeline predicts classes {list(fitted)}, expected 0..{len(classes) - 1}"
        )
    n_in = getattr(pipeline, "n_features_in_", None)
    if n_in is not None and n_in != len(meta["feature_names"]):
        raise ModelRefused(
            f"{where}: the pipeline takes {n_in} features, the metadata names "
            f"{len(meta['feature_names'])}"
        )
    installed = library_versions()
    for name in CHECKED_LIBRARIES:
        trained = meta["versions"].get(name)
        if trained is None:
            continue  # not used when the model was fitted
        if _minor(trained) != _minor(installed.get(name)):
            raise ModelRefused(
                f"{where}: fitted with {name} {trained}, but this oracle has "
                f"{installed.get(name) or 'none'}; refit the model here or install "
                f"{name}=={trained}"
            )
