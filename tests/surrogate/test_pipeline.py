"""The thesis's preprocessing: every step switchable, resampling only in fit, PCA's variance,
and held-out splits that never put one episode on both sides."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from sklearn.base import BaseEstimator, ClassifierMixin

from oracle_service.domain.features import FEATURE_NAMES
from oracle_service.surrogate_model import LaneOneHot
from surrogate import features as sf
from surrogate.fitting import make_splits
from surrogate.pipeline import THESIS, Preprocessing, build_pipeline, encode
from surrogate.report import THESIS_RF_CONFUSION, confusion_scores


class Recorder(ClassifierMixin, BaseEstimator):
    """Remembers what reached it in fit and in predict."""

    def fit(self, X, y):
        self.fit_rows_ = len(X)
        self.fit_counts_ = np.bincount(y)
        self.classes_ = np.unique(y)
        return self

    def predict_proba(self, X):
        self.predict_rows_ = len(X)
        proba = np.zeros((len(X), len(self.classes_)))
        proba[:, 0] = 1.0
        return proba


def with_recorder(pipeline):
    pipeline.steps[-1] = ("model", Recorder())
    return pipeline


@pytest.mark.parametrize("resample", ["smote", "down"])
def test_resampling_happens_in_fit_only(labeled_frame: pd.DataFrame, resample: str) -> None:
    X = sf.matrix(labeled_frame, "scene")
    y, _ = encode(labeled_frame["action"])
    prep = Preprocessing(resample=resample, pca=None)
    pipe = with_recorder(build_pipeline("rf", "scene", prep))
    pipe.fit(X, y)
    model = pipe.named_steps["model"]
    counts = np.bincount(y)
    # The model was fitted on balanced classes...
    assert len(set(model.fit_counts_.tolist())) == 1
    expected = counts.max() if resample == "smote" else counts.min()
    assert model.fit_counts_[0] == expected and model.fit_rows_ != len(y)
    # ... but predicting sees every row it is given, unresampled.
    pipe.predict_proba(X[:37])
    assert model.predict_rows_ == 37


def test_pca_keeps_the_asked_share_of_variance(labeled_frame: pd.DataFrame) -> None:
    X = sf.matrix(labeled_frame, "raw")
    y, _ = encode(labeled_frame["action"])
    pipe = build_pipeline("rf", "raw", Preprocessing(resample="none", pca=0.98))
    pipe.fit(X, y)
    pca = pipe.named_steps["pca"]
    kept = pca.explained_variance_ratio_.sum()
    assert kept >= 0.98
    # The smallest such number of components: one fewer would keep less than 98%.
    assert pca.explained_variance_ratio_[:-1].sum() < 0.98
    assert pca.n_components_ < X.shape[1]


def test_every_step_can_be_switched_off() -> None:
    full = build_pipeline("rf", "scene", THESIS)
    assert list(full.named_steps) == ["onehot", "constant", "scale", "resample", "pca", "model"]
    bare = build_pipeline(
        "rf",
        "scene",
        Preprocessing(onehot=False, constant=False, scale=False, resample="none", pca=None),
    )
    assert list(bare.named_steps) == ["model"]
    with pytest.raises(ValueError, match="resample must be one of"):
        Preprocessing(resample="oversample")
    with pytest.raises(ValueError, match="pca must be"):
        Preprocessing(pca=1.5)


def test_constant_columns_are_dropped(labeled_frame: pd.DataFrame) -> None:
    X = sf.matrix(labeled_frame, "raw")  # v0_presence is always 1: constant
    pipe = build_pipeline(
        "rf", "raw", Preprocessing(onehot=False, scale=False, resample="none", pca=None)
    )
    pipe.fit(X, encode(labeled_frame["action"])[0])
    kept = pipe.named_steps["constant"].get_support()
    assert not kept[FEATURE_NAMES["raw"].index("v0_presence")]
    assert kept.sum() == int((X.std(axis=0) > 0).sum())


def test_lane_one_hot() -> None:
    X = np.array([[7.0, 0.1], [9.0, 4.2], [1.0, 11.7], [2.0, -3.0]])
    out = LaneOneHot(column=1, divisor=4.0, lanes=4).fit(X).transform(X)
    assert out[:, 0].tolist() == [7, 9, 1, 2]  # the other columns stay, in order
    assert out[:, 1:].tolist() == [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1], [1, 0, 0, 0]]


def test_episode_split_keeps_episodes_whole(labeled_frame: pd.DataFrame) -> None:
    episodes, density = make_splits(labeled_frame, 0.25, None, seed=1)
    ep = labeled_frame["episode"].to_numpy()
    assert not set(ep[episodes.train]) & set(ep[episodes.test])
    assert len(episodes.train) + len(episodes.test) == len(labeled_frame)
    share = len(set(ep[episodes.test])) / len(set(ep))
    assert 0.15 < share < 0.35
    dens = labeled_frame["vehicles_density"].to_numpy()
    low, high = dens.min() + 0.8 * (dens.max() - dens.min()), dens.max()
    assert (dens[density.test] >= low).all() and (dens[density.train] < low).all()
    assert high == dens[density.test].max()


def test_explicit_density_range(labeled_frame: pd.DataFrame) -> None:
    _, density = make_splits(labeled_frame, 0.2, (0.5, 1.0), seed=0)
    dens = labeled_frame["vehicles_density"].to_numpy()
    assert ((dens[density.test] >= 0.5) & (dens[density.test] <= 1.0)).all()
    assert ((dens[density.train] < 0.5) | (dens[density.train] > 1.0)).all()


def test_the_thesis_confusion_matrix_scores() -> None:
    scores = confusion_scores(THESIS_RF_CONFUSION)
    assert scores["accuracy"] == pytest.approx(0.5378, abs=1e-4)  # its reported 53.78%
    assert scores["macro_f1"] == pytest.approx(0.332, abs=1e-3)


def test_encode_maps_labels_to_a_range() -> None:
    y, classes = encode([4, 1, 4, 3])
    assert classes == [1, 3, 4] and y.tolist() == [2, 0, 2, 1]
