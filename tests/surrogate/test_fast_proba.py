"""The served model's prediction for XGBoost pipelines (``SurrogateModel._fast_proba``): the
pipeline's own probabilities to the last bit, without scikit-learn's or XGBoost's wrappers on
each call. In process, a small model fitted here."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from oracle_service.domain import features as F
from oracle_service.surrogate_model import load, save
from surrogate.pipeline import build_pipeline

pytest.importorskip("xgboost")


@pytest.mark.parametrize("preset", ["scene", "thesis"])
def test_an_xgboost_pipeline_predicts_its_own_numbers_without_its_wrappers(
    tmp_path: Path, preset: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sklearn.feature_selection import VarianceThreshold
    from xgboost import XGBClassifier

    from surrogate.fitting import PRESETS

    rng = np.random.default_rng(1)
    width = len(F.FEATURE_NAMES["scene"])
    X = rng.normal(size=(300, width))
    X[:, 1] = rng.integers(0, 4, 300)  # the ego's lane, one-hot encoded by the scene preset
    X[:, 7] = 0.0  # a constant column, which the selector drops
    y = rng.integers(0, 5, 300)
    pipeline = build_pipeline("xgb", "scene", PRESETS[preset])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipeline.fit(X, y)
    meta = {"feature_set": "scene", "classes": [0, 1, 2, 3, 4], "data_sha256": "sha256:0"}
    loaded = load(save(tmp_path / "m.skops", pipeline, {**meta, "model": "xgb"}))
    assert loaded._fast_proba is not None
    expected = [loaded.pipeline.predict_proba(X[:n]) for n in (1, 17, 300)]

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a wrapper was called")

    monkeypatch.setattr(VarianceThreshold, "transform", refuse)
    monkeypatch.setattr(XGBClassifier, "predict_proba", refuse)
    for n, proba in zip((1, 17, 300), expected, strict=True):
        got = loaded.predict_proba(X[:n])
        assert got.dtype == proba.dtype and got.shape == proba.shape
        np.testing.assert_array_equal(got, proba)
    # An array the selector would refuse still gets its refusal (from the selector itself).
    monkeypatch.undo()
    with pytest.raises(ValueError, match="features"):
        loaded.predict_proba(X[:5, :-1])


def test_other_pipelines_take_the_step_by_step_way(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    X = rng.normal(size=(100, len(F.FEATURE_NAMES["scene"])))
    y = rng.integers(0, 3, 100)
    pipeline = build_pipeline("rf", "scene")
    pipeline.fit(X, y)
    meta = {"feature_set": "scene", "classes": [0, 1, 2], "data_sha256": "sha256:0", "model": "rf"}
    loaded = load(save(tmp_path / "m.skops", pipeline, meta))
    assert loaded._fast_proba is None
    np.testing.assert_array_equal(loaded.predict_proba(X), pipeline.predict_proba(X))
