"""The surrogate model file: a fitted pipeline plus the metadata that says what it may answer.

A model file (``*.skops``) is a :mod:`skops.io` archive of ``{"format": 2, "pipeline": …,
"meta": "<JSON>"}``. skops stores objects as a JSON schema plus numpy arrays and never unpickles:
loading rebuilds only numpy's and Python's types, which skops trusts by itself, and those of
:func:`trusted_types`, the estimators the project's own writer puts in a pipeline (its models,
preprocessing steps and samplers, what they hold once fitted, :class:`LaneOneHot`). No other
scikit-learn estimator is trusted: skops's list of all of them is never built, since building it
imports every scikit-learn module (:func:`skops_io`). A file holding any other type is refused
before anything in it is built. XGBoost's booster travels as XGBoost's own serialized model (the
bytes of ``Booster.save_raw``), which XGBoost parses; no pickle is involved. Files in another
format — the joblib/pickle files of format 1 included — are refused without being opened as
pickles; ``python -m surrogate.convert`` re-saves a file that you trust. Before anything of the
archive is read, the sizes its central directory declares are summed and an archive that would
unpack to more than ``max_unpacked_bytes`` (``ORACLE_SURROGATE_MAX_UNPACKED_MB``) is refused: a
2 MB zip of a 2 GB array took 11.7 s and 4.2 GB of memory to be refused otherwise (Python's
zipfile never yields more than an entry declares).

A refusal names the file by its name only (``/ready`` and ``GET /backend`` show it to any API
key), and every path that is not a regular file this process may read (missing, forbidden, a
directory, a name too long) is refused in the same words: a refusal does not tell whether
something exists there.

``meta`` holds the feature set and the exact feature names it was fitted on (with
:data:`oracle_service.domain.features.FEATURE_VERSION`), the classes as action indices, the library
versions it was fitted with, the envs its data came from, the sha256 of its training data, and
its held-out scores. :func:`load` refuses a file — with a message naming the mismatch — when any
of that disagrees with this oracle (another feature definition, another scikit-learn, …), since
a model read by other library versions can silently change predictions. A refusal never quotes
the file's bytes: values from the metadata appear only when they are short plain words.

The pipeline's last step predicts encoded classes ``0..k-1``; ``meta["classes"][j]`` is the action
of column ``j`` of ``predict_proba``. Loading needs no code from ``surrogate/``.

Imported only when a surrogate is used: it needs numpy, scikit-learn and skops.

The folder holds the file's parts: :mod:`~oracle_service.surrogate_model.checks` (what a file's
metadata and pipeline must agree on), :mod:`~oracle_service.surrogate_model.imports`
(imbalanced-learn imported without scikit-learn's test utilities) and
:mod:`~oracle_service.surrogate_model.predict` (the served prediction of the XGBoost pipelines).
The file's own code is this package's: every model file written names :class:`LaneOneHot` by
its module, ``oracle_service.surrogate_model.LaneOneHot``, and is refused once that name no
longer is the class's (tests/surrogate/test_model_file.py holds it).
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import stat
import sys
import threading
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, BinaryIO

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin

from oracle_service.domain import features as F
from oracle_service.errors import ModelRefused
from oracle_service.surrogate_model.checks import CHECKED_LIBRARIES, check, library_versions
from oracle_service.surrogate_model.imports import import_imbalanced_learn
from oracle_service.surrogate_model.predict import fast_proba

__all__ = [
    "CHECKED_LIBRARIES",
    "LaneOneHot",
    "ModelRefused",
    "SurrogateModel",
    "library_versions",
    "load",
    "save",
]

FORMAT = 2
#: The name the writers give a model file by default.
SUFFIX = ".skops"
#: [bytes] the most a model archive may unpack to, by default (the project's models: < 1 MB).
MAX_UNPACKED_BYTES = 512_000_000
_NAME_SHOWN = 80  # [chars] of a file name quoted in a refusal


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


@functools.cache
def trusted_types() -> tuple[str, ...]:
    """Every type beyond numpy's and Python's that a pipeline written by ``python -m
    surrogate.fit`` may hold (each model of ``surrogate.pipeline``, its preprocessing steps and
    samplers, and what they hold once fitted), by the fully qualified names skops records. They
    are the only estimators this oracle trusts: skops's own list of every scikit-learn estimator
    is never built (:func:`skops_io`). Computed from the classes, so a library moving a class to
    another private module keeps loading; importing them costs little beside imbalanced-learn's
    pipeline, which every model needs and which imports those modules already (scikit-learn's
    test utilities apart: :mod:`oracle_service.surrogate_model.imports`)."""
    import_imbalanced_learn()
    from imblearn.over_sampling import SMOTE, RandomOverSampler
    from imblearn.pipeline import Pipeline
    from imblearn.under_sampling import RandomUnderSampler
    from sklearn.decomposition import PCA
    from sklearn.ensemble import RandomForestClassifier, VotingClassifier
    from sklearn.feature_selection import VarianceThreshold
    from sklearn.neighbors import NearestNeighbors
    from sklearn.neural_network import MLPClassifier
    from sklearn.neural_network._stochastic_optimizers import AdamOptimizer, SGDOptimizer
    from sklearn.preprocessing import LabelBinarizer, LabelEncoder, StandardScaler
    from sklearn.svm import SVC
    from sklearn.tree import DecisionTreeClassifier
    from sklearn.tree._tree import Tree
    from sklearn.utils import Bunch

    classes: list[type] = [
        Pipeline, SMOTE, RandomOverSampler, RandomUnderSampler, LaneOneHot,  # the steps
        VarianceThreshold, StandardScaler, PCA,
        RandomForestClassifier, VotingClassifier, MLPClassifier, SVC,  # the models
        DecisionTreeClassifier, Tree, AdamOptimizer, SGDOptimizer, Bunch,  # what they hold
        LabelEncoder, LabelBinarizer, NearestNeighbors,
    ]  # fmt: skip
    try:
        from xgboost import Booster, XGBClassifier
    except ImportError:  # an oracle without xgboost serves the other models
        pass
    else:
        classes += [XGBClassifier, Booster]
    return tuple(f"{c.__module__}.{c.__qualname__}" for c in classes)


_skops_lock = threading.Lock()


def skops_io() -> ModuleType:
    """:mod:`skops.io`, imported without its list of every scikit-learn estimator.

    skops builds its default trusted types when it is imported, by calling
    ``sklearn.utils.all_estimators()``, which imports every module of scikit-learn (and
    PyTorch, where installed, through scikit-learn's array-API shims): 1.2 s and more of a
    model's first load, for a list the oracle does not use, since it names the estimators it
    trusts (:func:`trusted_types`). So skops is imported while that function answers "none";
    its other defaults (numpy's and Python's types, scipy's ufuncs, scikit-learn's loss
    internals) are as skops makes them. A process that imported skops before (a test) has the
    full list; :func:`untrusted` refuses the scikit-learn types outside :func:`trusted_types`
    itself, so what loads never depends on who imported skops first."""
    with _skops_lock:
        if "skops.io" not in sys.modules:
            import sklearn.utils

            every = sklearn.utils.all_estimators
            sklearn.utils.all_estimators = _no_estimators
            try:
                import skops.io
            finally:
                sklearn.utils.all_estimators = every
    import skops.io

    return skops.io


def _no_estimators(type_filter: Any = None) -> list[tuple[str, type]]:
    return []


def untrusted(schema: bytes, types: set[str] | None = None) -> list[str]:
    """The scikit-learn types a skops archive's ``schema.json`` names outside
    :func:`trusted_types`, and of ``types`` (the archive's other untrusted types, as skops
    lists them) those outside it too; sorted."""
    named: set[str] = set()
    stack = [json.loads(schema)]
    while stack:
        node = stack.pop()
        if isinstance(node, dict):
            module, name = node.get("__module__"), node.get("__class__")
            if isinstance(module, str) and isinstance(name, str) and module.startswith("sklearn."):
                named.add(f"{module}.{name}")
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return sorted((named | (types or set())) - set(trusted_types()))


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
    check(full, pipeline, str(path))
    sio = skops_io()
    payload = {"format": FORMAT, "pipeline": pipeline, "meta": json.dumps(full)}
    data = sio.dumps(payload, compression=zipfile.ZIP_DEFLATED)
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        schema = archive.read("schema.json")
    foreign = untrusted(schema, set(sio.get_untrusted_types(data=data)))
    if foreign:  # a new kind of step: add it to trusted_types() once it is known to be safe
        raise TypeError(f"the pipeline holds types the oracle would refuse: {foreign}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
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

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """``pipeline.predict_proba(X)``, step by step: each step that transforms at predict time
        (not a sampler, not ``passthrough``) then the model's ``predict_proba``, as the pipeline
        does it without metadata routing, less the pipeline's own checks on every call (a tenth
        of a 256-row prediction)."""
        fast = self._fast_proba
        if fast is not None:
            return fast(X)
        steps = getattr(self.pipeline, "steps", None)
        if steps is None:
            return self.pipeline.predict_proba(X)
        for _, step in steps[:-1]:
            if step is not None and step != "passthrough" and not hasattr(step, "fit_resample"):
                X = step.transform(X)
        return steps[-1][1].predict_proba(X)

    @functools.cached_property
    def _fast_proba(self) -> Callable[[np.ndarray], np.ndarray] | None:
        """:func:`oracle_service.surrogate_model.predict.fast_proba` of the pipeline, made once."""
        return fast_proba(self.pipeline)

    def predict(self, batch: F.Batch) -> tuple[np.ndarray, np.ndarray]:
        """The most probable action of every row and its probability."""
        actions, confidences, _ = self.predict_with_margin(batch)
        return actions, confidences

    def predict_with_margin(self, batch: F.Batch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`predict`, with the margin: the top probability minus the second (1 for a
        model of one class). A small margin is a state the model hesitates between two actions
        on, the first the asynchronous teacher asks about."""
        X = F.features(batch, self.feature_set)
        proba = self.predict_proba(X)
        rows = np.arange(len(proba))
        best = np.argmax(proba, axis=1)
        classes = np.asarray(self.meta["classes"], dtype=np.int64)
        top = proba[rows, best]
        if proba.shape[1] > 1:
            second = np.partition(proba, -2, axis=1)[:, -2]
        else:
            second = np.zeros_like(top)
        return classes[best], top, top - second


def shown_name(path: Path | str) -> str:
    """How a refusal or a status names a model file: its name, not where it lies."""
    name = Path(path).name or str(path)
    return name if len(name) <= _NAME_SHOWN else name[:_NAME_SHOWN] + "…"


def load(path: Path | str, max_unpacked_bytes: int = MAX_UNPACKED_BYTES) -> SurrogateModel:
    """Load and check a model file, or raise :class:`ModelRefused` saying why not."""
    start = time.perf_counter()
    path = Path(path)
    name = shown_name(path)
    with _open(path) as file:
        size = os.fstat(file.fileno()).st_size
        payload = _read(file, name, max_unpacked_bytes)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelRefused(
            f"{name} is not a surrogate model file of format {FORMAT} "
            "(make one with `python -m surrogate.fit`)"
        )
    pipeline = payload.get("pipeline")
    try:
        meta = json.loads(payload["meta"])
    except (KeyError, TypeError, ValueError):
        meta = None
    if not isinstance(meta, dict) or pipeline is None:
        raise ModelRefused(f"{name} lacks its pipeline or its metadata")
    check(meta, pipeline, name)
    _single_threaded(pipeline)
    return SurrogateModel(
        pipeline=pipeline,
        meta=meta,
        path=str(path),
        load_seconds=time.perf_counter() - start,
        size_bytes=size,
    )


def _open(path: Path) -> BinaryIO:
    """``path`` opened for reading, checked to be a regular file (the one then read: no
    second lookup). Missing, forbidden, a directory or a FIFO (opened without blocking), a
    name the file system refuses: one refusal, which does not say which."""
    nowhere = ModelRefused(
        f"no surrogate model file at {shown_name(path)} that this oracle can read"
    )
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except (OSError, ValueError):  # ValueError: a NUL in the path
        raise nowhere from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise nowhere
    return os.fdopen(fd, "rb")


def _read(file: BinaryIO, name: str, max_unpacked_bytes: int) -> Any:
    """The file's objects, built by skops from trusted types only, once its central directory
    says it unpacks to at most ``max_unpacked_bytes``. Nothing of the file is quoted in a
    refusal: its bytes are whatever whoever wrote it chose."""
    cannot = f"{name} could not be loaded as a surrogate model"
    if not zipfile.is_zipfile(file):
        raise ModelRefused(
            f"{cannot}: it is not a skops model file (format {FORMAT}). Model files in other "
            "formats, such as the joblib/pickle files of format 1, are refused and never "
            "unpickled: re-save one that you trust with `python -m surrogate.convert OLD "
            f"NEW{SUFFIX}`, or refit with `python -m surrogate.fit ... --out NEW{SUFFIX}`"
        )
    damaged = f"{cannot}: the skops archive is damaged or not a model"
    foreign = ModelRefused(
        f"{cannot}: it holds object types outside those a model written by "
        "`python -m surrogate.fit` holds, and none of them was built"
    )
    try:
        with zipfile.ZipFile(file) as archive:  # reads the central directory only
            unpacked = sum(entry.file_size for entry in archive.infolist())
            if unpacked > max_unpacked_bytes:
                raise ModelRefused(
                    f"{cannot}: it would unpack to {unpacked / 1e6:,.0f} MB, over the limit of "
                    f"{max_unpacked_bytes / 1e6:,.0f} MB (ORACLE_SURROGATE_MAX_UNPACKED_MB); "
                    "nothing of it was read"
                )
            outside = untrusted(archive.read("schema.json"))
    except ModelRefused:
        raise
    except Exception as exc:  # no schema, bad JSON, a broken entry, ...
        raise ModelRefused(f"{damaged} ({type(exc).__name__})") from exc
    if outside:
        raise foreign
    file.seek(0)
    sio = skops_io()
    from skops.io.exceptions import UntrustedTypesFoundException

    try:
        return sio.load(file, trusted=list(trusted_types()))
    except UntrustedTypesFoundException as exc:
        raise foreign from exc
    except Exception as exc:  # a damaged archive fails in many ways
        raise ModelRefused(f"{damaged} ({type(exc).__name__})") from exc


def _single_threaded(estimator: Any) -> None:
    """Predict on the calling thread: a server worker owns one core, and thread pools that
    wait for busy cores made a 256-row prediction 4x slower here."""
    params = estimator.get_params() if hasattr(estimator, "get_params") else {}
    changes = {key: 1 for key in params if key == "n_jobs" or key.endswith("__n_jobs")}
    if changes:
        estimator.set_params(**changes)
