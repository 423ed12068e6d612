"""The thesis's preprocessing and models, as one imbalanced-learn ``Pipeline`` per model.

Steps, in order, each switchable (:class:`Preprocessing`):

1. ``onehot`` — the ego's lane id one-hot (:class:`~oracle_service.surrogate_model.LaneOneHot`);
2. ``constant`` — drop constant columns (``VarianceThreshold(0)``: the thesis's "presence"
   columns that never change);
3. ``scale`` — ``StandardScaler``;
4. ``resample`` — ``down`` (``RandomUnderSampler``: every class cut to the smallest) or
   ``smote`` (``SMOTE``: the minority classes oversampled). Inside the imbalanced-learn pipeline
   a sampler runs in ``fit`` only: predictions never see it;
5. ``pca`` — PCA keeping a share of the variance (the thesis: 0.98);
6. the model: ``rf`` random forest, ``xgb`` XGBoost, ``voting`` soft vote of the three others
   that give probabilities (rf, xgb, mlp), ``mlp`` multi-layer perceptron, ``svc`` support
   vector classifier (with Platt probabilities).

The one-hot comes first because it addresses a column by position, before any is dropped.
Every model is fitted on encoded labels ``0..k-1`` (see :func:`encode`), which XGBoost needs;
the model file maps them back to actions.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from imblearn.over_sampling import SMOTE
from imblearn.pipeline import Pipeline
from imblearn.under_sampling import RandomUnderSampler
from sklearn.decomposition import PCA
from sklearn.ensemble import RandomForestClassifier, VotingClassifier
from sklearn.feature_selection import VarianceThreshold
from sklearn.neural_network import MLPClassifier
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC
from xgboost import XGBClassifier

from oracle_service.domain.features import FEATURE_NAMES, LANE_COLUMN
from oracle_service.surrogate_model import LaneOneHot

Model = Literal["rf", "xgb", "voting", "mlp", "svc"]
Resampler = Literal["none", "down", "smote"]
MODELS: tuple[str, ...] = typing.get_args(Model)
RESAMPLERS: tuple[str, ...] = typing.get_args(Resampler)


@dataclass(frozen=True)
class Preprocessing:
    """Which of the thesis's steps run. The defaults are the thesis's: all of them."""

    onehot: bool = True
    constant: bool = True
    scale: bool = True
    resample: str = "smote"  # none | down | smote
    pca: float | None = 0.98  # share of variance kept; None: no PCA

    def __post_init__(self) -> None:
        if self.resample not in RESAMPLERS:
            raise ValueError(f"resample must be one of {RESAMPLERS}, got {self.resample!r}")
        if self.pca is not None and not 0.0 < self.pca <= 1.0:
            raise ValueError(f"pca must be a share of variance in (0, 1], got {self.pca}")

    def describe(self) -> str:
        steps = [
            "one-hot lane" if self.onehot else "",
            "drop constant" if self.constant else "",
            "scale" if self.scale else "",
            {"none": "", "down": "downsample", "smote": "SMOTE"}[self.resample],
            f"PCA {self.pca:g}" if self.pca is not None else "",
        ]
        return " → ".join(s for s in steps if s) or "none"


THESIS = Preprocessing()
#: What serves best on scene features: trees need neither scaling nor PCA, and the class
#: weights of the model handle the imbalance without synthetic samples.
SCENE = Preprocessing(onehot=True, constant=True, scale=False, resample="none", pca=None)


def encode(y: Any) -> tuple[np.ndarray, list[int]]:
    """Labels → ``0..k-1`` and the sorted classes (action indices) they stand for."""
    classes, encoded = np.unique(np.asarray(y, dtype=np.int64), return_inverse=True)
    return encoded.astype(np.int64), [int(c) for c in classes]


def make_model(name: str, seed: int = 0, n_jobs: int = 1) -> Any:
    if name == "rf":
        return RandomForestClassifier(
            n_estimators=150,
            min_samples_leaf=2,
            class_weight="balanced_subsample",
            n_jobs=n_jobs,
            random_state=seed,
        )
    if name == "xgb":
        # 60 rounds of depth 8 score as 300 of depth 6 on 30k heuristic labels (held-out
        # macro-F1 0.940 vs 0.941) and predict 4x faster, which the batch throughput needs.
        return XGBClassifier(
            n_estimators=60,
            max_depth=8,
            learning_rate=0.3,
            subsample=0.9,
            colsample_bytree=0.9,
            tree_method="hist",
            n_jobs=n_jobs,
            random_state=seed,
        )
    if name == "mlp":
        return MLPClassifier(
            hidden_layer_sizes=(128, 64), early_stopping=True, max_iter=300, random_state=seed
        )
    if name == "svc":
        return SVC(C=10.0, gamma="scale", probability=True, random_state=seed)
    if name == "voting":
        return VotingClassifier(
            [(m, make_model(m, seed, n_jobs)) for m in ("rf", "xgb", "mlp")], voting="soft"
        )
    raise ValueError(f"unknown model {name!r}; known: {', '.join(MODELS)}")


def build_pipeline(
    model: str,
    feature_set: str,
    preprocessing: Preprocessing = THESIS,
    seed: int = 0,
    n_jobs: int = 1,
    lanes: int = 4,
) -> Pipeline:
    """The pipeline for ``model`` on ``feature_set`` with the chosen steps."""
    steps: list[tuple[str, Any]] = []
    if preprocessing.onehot:
        column, divisor = LANE_COLUMN[feature_set]
        index = FEATURE_NAMES[feature_set].index(column)
        steps.append(("onehot", LaneOneHot(column=index, divisor=divisor, lanes=lanes)))
    if preprocessing.constant:
        steps.append(("constant", VarianceThreshold(0.0)))
    if preprocessing.scale:
        steps.append(("scale", StandardScaler()))
    if preprocessing.resample == "down":
        steps.append(("resample", RandomUnderSampler(random_state=seed)))
    elif preprocessing.resample == "smote":
        steps.append(("resample", SMOTE(random_state=seed)))
    if preprocessing.pca is not None:
        steps.append(("pca", PCA(n_components=preprocessing.pca, random_state=seed)))
    steps.append(("model", make_model(model, seed, n_jobs)))
    return Pipeline(steps)
