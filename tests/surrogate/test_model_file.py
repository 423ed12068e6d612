"""The model file: saved with its metadata, loaded back identical, refused when it does not fit."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import skops.io as sio

from oracle_service.domain import features as F
from oracle_service.errors import ModelRefused
from oracle_service.surrogate_model import library_versions, load, save, trusted_types
from surrogate.features import batch_of
from surrogate.pipeline import MODELS, build_pipeline


def read(model_file: Path) -> dict:
    """The file's payload with its metadata decoded (the file keeps it as JSON text)."""
    payload = sio.load(model_file, trusted=trusted_types())
    return {**payload, "meta": json.loads(payload["meta"])}


def tampered(model_file: Path, tmp_path: Path, change) -> Path:
    payload = read(model_file)
    change(payload)
    out = tmp_path / "tampered.skops"
    sio.dump({**payload, "meta": json.dumps(payload["meta"])}, out)
    return out


def test_round_trip_predicts_the_same(model_file: Path, labeled_frame: pd.DataFrame) -> None:
    model = load(model_file)
    meta = model.meta
    assert meta["feature_set"] == "scene" and meta["model"] == "rf"
    assert meta["feature_names"] == list(F.FEATURE_NAMES["scene"])
    assert meta["data_sha256"].startswith("sha256:") and meta["train_rows"] > 0
    assert set(meta["versions"]) >= {"python", "numpy", "scikit-learn"}
    assert "xgboost" not in meta["versions"]  # only the libraries the pipeline uses
    assert sorted(meta["classes"]) == meta["classes"]
    batch = batch_of(labeled_frame["observation"][:50])
    actions, confidence = model.predict(batch)
    payload = read(model_file)
    proba = payload["pipeline"].predict_proba(F.features(batch, "scene"))
    np.testing.assert_array_equal(actions, np.asarray(meta["classes"])[proba.argmax(1)])
    np.testing.assert_allclose(confidence, proba.max(1))
    assert model.size_bytes == model_file.stat().st_size
    assert model.model_id.startswith("rf/scene@")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda p: p["meta"].update(feature_version=F.FEATURE_VERSION + 1), "features version"),
        (
            lambda p: p["meta"].update(feature_names=p["meta"]["feature_names"][:-1]),
            "other columns",
        ),
        (lambda p: p["meta"].update(feature_set="pixels"), "unknown feature set pixels"),
        (lambda p: p["meta"].update(feature_set="\x1b[2J" * 9), "unknown feature set an unr"),
        (lambda p: p["meta"].update(classes=[0, 0, 1]), "not distinct action indices"),
        (lambda p: p["meta"].update(classes=[0, 1, 9]), "not distinct action indices"),
        (lambda p: p["meta"].update(classes=[0, 1]), "other classes than the metadata's 0..1"),
        (lambda p: p["meta"].update(classes="0,1,2"), "are not distinct action indices"),
        (lambda p: p["meta"].update(feature_names=None), "metadata is malformed \\(TypeError"),
        (lambda p: p.update(pipeline={"not": "a model"}), "not a classifier with probabilities"),
        (lambda p: p.update(meta="{"), "lacks its pipeline or its metadata"),
        (lambda p: p["meta"]["versions"].update({"scikit-learn": "0.1.0"}), "scikit-learn 0.1.0"),
        (lambda p: p["meta"].pop("data_sha256"), "lacks ['data_sha256']"),
        (lambda p: p.update(format=99), "not a surrogate model file of format 2"),
        # Fields the service shows or reads per request (a probe made each one a 500 or a
        # crash at start, or echoed it in GET /backend):
        (lambda p: p["meta"].update(data_sha256=5), "data_sha256 is not a sha256 digest"),
        (lambda p: p["meta"].update(model="<script>" * 9), "model name is not a plain word"),
        (lambda p: p["meta"].update(envs="highway"), "envs are not among"),
        (lambda p: p["meta"].update(envs=["mars"]), "envs are not among"),
        (lambda p: p["meta"].update(recommended_min_confidence="0.9"), "not in [0, 1] or null"),
        (lambda p: p["meta"].update(scores="x"), "scores are unreadable"),
        (lambda p: p["meta"].update(scores={"macro_f1": "x"}), "scores are unreadable"),
    ],
)
def test_refused_with_the_reason(model_file: Path, tmp_path: Path, change, message: str) -> None:
    with pytest.raises(ModelRefused, match=message.replace("[", r"\[").replace("]", r"\]")):
        load(tampered(model_file, tmp_path, change))


def test_refused_files(tmp_path: Path) -> None:
    with pytest.raises(ModelRefused, match="no surrogate model file at"):
        load(tmp_path / "missing.skops")
    garbage = tmp_path / "garbage.skops"
    garbage.write_bytes(b"\x00not a model at all")
    with pytest.raises(ModelRefused, match="not a skops model file") as refused:
        load(garbage)
    assert "not a model at all" not in str(refused.value)
    with pytest.raises(ModelRefused, match=r"no surrogate model file at 0+…"):
        load(tmp_path / ("0" * 5000))  # longer than any file name (a fuzzer found the 500)
    other = tmp_path / "other.skops"
    sio.dump({"weights": [1, 2, 3]}, other)
    with pytest.raises(ModelRefused, match="not a surrogate model file"):
        load(other)
    damaged = tmp_path / "damaged.skops"
    damaged.write_bytes(other.read_bytes()[:-40])  # a torn copy
    with pytest.raises(ModelRefused, match="could not be loaded as a surrogate model"):
        load(damaged)


def test_versions_are_the_installed_ones() -> None:
    versions = library_versions()
    from importlib.metadata import version

    assert versions["scikit-learn"] == version("scikit-learn")
    assert versions["numpy"] == np.__version__
    json.dumps(versions)  # plain data in the metadata


def test_convert_resaves_a_trusted_old_file(
    model_file: Path, tmp_path: Path, labeled_frame: pd.DataFrame
) -> None:
    import joblib

    from surrogate import convert

    payload = read(model_file)
    old = tmp_path / "old.joblib"
    joblib.dump({"format": 1, "pipeline": payload["pipeline"], "meta": payload["meta"]}, old)
    with pytest.raises(ModelRefused, match=r"surrogate\.convert"):
        load(old)
    new = tmp_path / "new.skops"
    assert convert.main([str(old), str(new)]) == 0
    converted, original = load(new), load(model_file)
    assert converted.meta["versions"] == original.meta["versions"]
    batch = batch_of(labeled_frame["observation"][:50])
    np.testing.assert_array_equal(converted.predict(batch)[0], original.predict(batch)[0])
    assert convert.main([str(model_file), str(tmp_path / "again.skops")]) == 2  # not joblib


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("preset", ["thesis", "scene"])
def test_every_model_the_writer_makes_loads(tmp_path: Path, model: str, preset: str) -> None:
    """Each model × preset that surrogate.fit can save holds only types the oracle trusts, and
    predicts the same after loading."""
    import warnings

    from surrogate.fitting import PRESETS

    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, len(F.FEATURE_NAMES["scene"])))
    y = rng.integers(0, 3, 200)
    pipeline = build_pipeline(model, "scene", PRESETS[preset])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SVC's probability deprecation, MLP convergence
        pipeline.fit(X, y)
    meta = {"feature_set": "scene", "classes": [1, 3, 4], "data_sha256": "sha256:0", "model": model}
    loaded = load(save(tmp_path / "m.skops", pipeline, meta))
    np.testing.assert_allclose(loaded.pipeline.predict_proba(X), pipeline.predict_proba(X))
    # The oracle's step-by-step prediction is the pipeline's, to the last bit.
    np.testing.assert_array_equal(loaded.predict_proba(X), loaded.pipeline.predict_proba(X))


def doubled(X: np.ndarray) -> np.ndarray:
    return 2 * X


def test_the_writer_refuses_a_pipeline_the_oracle_would_refuse(tmp_path: Path) -> None:
    from sklearn.preprocessing import FunctionTransformer

    rng = np.random.default_rng(0)
    X = rng.normal(size=(100, len(F.FEATURE_NAMES["scene"])))
    pipeline = build_pipeline("rf", "scene")
    pipeline.steps.insert(0, ("custom", FunctionTransformer(doubled)))  # our own: untrusted
    pipeline.fit(X, rng.integers(0, 3, 100))
    meta = {"feature_set": "scene", "classes": [1, 3, 4], "data_sha256": "sha256:0"}
    with pytest.raises(TypeError, match="types the oracle would refuse"):
        save(tmp_path / "m.skops", pipeline, meta)
    assert not (tmp_path / "m.skops").exists()


def test_a_model_file_names_its_lane_step_where_the_files_written_before_do(
    model_file: Path,
) -> None:
    """A model of the scene preprocessing (``surrogate.fit``'s file) holds the lane one-hot,
    recorded by its class's module: the name the files already written carry, which must keep
    loading (the class stays in ``oracle_service/surrogate_model/__init__.py``)."""
    with zipfile.ZipFile(model_file) as archive:
        stack, named = [json.loads(archive.read("schema.json"))], set()
    while stack:
        node = stack.pop()
        if isinstance(node, dict):
            named.add((node.get("__module__"), node.get("__class__")))
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    assert ("oracle_service.surrogate_model", "LaneOneHot") in named
    assert "oracle_service.surrogate_model.LaneOneHot" in trusted_types()
    assert load(model_file).meta["feature_set"] == "scene"
