"""``surrogate.fit``: the report a user reads and the model it saves."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from oracle_service.surrogate_model import load
from surrogate.features import batch_of
from surrogate.fit import main


@pytest.mark.slow  # fits every model of the report (10 s of CPU; 19 s on CI)
def test_report_and_saved_model(labeled_parquet: Path, tmp_path: Path, capsys) -> None:
    report, out = tmp_path / "report", tmp_path / "model.skops"
    code = main(
        [
            "--data",
            str(labeled_parquet),
            "--features",
            "both",
            "--model",
            "rf",
            "--preprocessing",
            "thesis,scene",
            "--tsne-rows",
            "200",
            "--report",
            str(report),
            "--out",
            str(out),
        ]
    )
    assert code == 0
    assert "saved rf on scene features" in capsys.readouterr().out
    text = (report / "report.md").read_text()
    # 2 feature sets x 2 preprocessings x 1 model x 2 splits, plus the thesis comparison.
    assert text.count("| rf | episodes |") == 4 and text.count("| rf | density |") == 4
    assert "53.78" in text and "macro-F1 0.332" in text
    assert "Recommended `surrogate_min_confidence`" in text or "No threshold is recommended" in text
    with (report / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 and all(0 <= float(r["macro_f1"]) <= 1 for r in rows)
    for name in ("tsne.png", "reliability.png", "confusion-raw-thesis-rf.png",
                 "confusion-scene-scene-rf.png"):  # fmt: skip
        assert (report / name).stat().st_size > 5000, name
    coverage = json.loads((report / "coverage.json").read_text())
    answered = [r["answered"] for r in coverage]
    assert answered == sorted(answered, reverse=True) and answered[0] == 1.0
    model = load(out)
    assert model.meta["coverage"] == coverage
    # the recommendation beside the report, for the commands that run the fit (study, demo)
    assert json.loads((report / "recommendation.json").read_text()) == {
        "threshold": model.meta["recommended_min_confidence"],
        "summary": model.meta["coverage_summary"],
    }
    assert model.meta["scores"]["macro_f1"] == pytest.approx(
        max(
            float(r["macro_f1"])
            for r in rows
            if r["features"] == "scene" and r["split"] == "episodes"
        )
    )
    # The scene features beat the raw ones on the same data: the point of the issue.
    best = {
        f: max(float(r["macro_f1"]) for r in rows if r["features"] == f) for f in ("raw", "scene")
    }
    assert best["scene"] > best["raw"] + 0.1


def test_xgboost_on_encoded_labels(labeled_parquet: Path, tmp_path: Path) -> None:
    out = tmp_path / "xgb.skops"
    code = main(
        ["--data", str(labeled_parquet), "--features", "scene", "--model", "xgb",
         "--preprocessing", "scene", "--no-density-split", "--tsne-rows", "0", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    model = load(out)
    assert model.meta["model"] == "xgb" and "xgboost" in model.meta["versions"]
    assert model.meta["scores"]["macro_f1"] > 0.5


def test_the_saved_model_is_refitted_on_every_row_unless_told_not_to(
    labeled_parquet: Path, labeled_frame, tmp_path: Path, capsys
) -> None:
    """The chosen fit is fitted again on the held-out episodes too (a label costs money: none
    is left out of the model that serves); its scores are the held-out fit's."""
    common = ["--data", str(labeled_parquet), "--features", "scene", "--model", "xgb",
              "--preprocessing", "scene", "--no-density-split", "--tsne-rows", "0"]  # fmt: skip
    assert main([*common, "--out", str(tmp_path / "all.skops")]) == 0
    assert f"fitted on every row ({len(labeled_frame)})" in capsys.readouterr().out
    assert main([*common, "--no-refit", "--out", str(tmp_path / "scored.skops")]) == 0
    assert "fitted on the training episodes" in capsys.readouterr().out
    refitted, scored = load(tmp_path / "all.skops"), load(tmp_path / "scored.skops")
    assert refitted.meta["train_rows"] == len(labeled_frame) and refitted.meta["refit"] is True
    assert scored.meta["train_rows"] < len(labeled_frame) and scored.meta["refit"] is False
    assert refitted.meta["scores"] == scored.meta["scores"]  # the held-out estimate, both
    assert refitted.meta["data_sha256"] != scored.meta["data_sha256"]
    # The held-out episodes' rows are in the refitted model's training: it fits them better.
    batch = batch_of(labeled_frame["observation"])
    truth = labeled_frame["action"].to_numpy()
    assert (refitted.predict(batch)[0] == truth).mean() > (scored.predict(batch)[0] == truth).mean()


def test_bad_input_is_named(tmp_path: Path, labeled_parquet: Path, capsys) -> None:
    assert main(["--data", str(tmp_path / "none.parquet")]) == 2
    assert "no dataset at" in capsys.readouterr().err
    text = tmp_path / "labels.parquet"
    text.write_text("episode,observation\n")
    assert main(["--data", str(text)]) == 2
    assert "is not a Parquet dataset" in capsys.readouterr().err
    assert main(["--data", str(labeled_parquet), "--preprocessing", "magic"]) == 2
    assert "unknown preprocessing preset(s) ['magic']" in capsys.readouterr().err
    assert main(["--data", str(labeled_parquet), "--preprocessing", "pixels:thesis"]) == 2
    assert "['pixels']" in capsys.readouterr().err
    assert main(["--data", str(labeled_parquet), "--pca", "2"]) == 2
    assert "pca must be a share of variance in (0, 1], got 2.0" in capsys.readouterr().err


def test_presets_per_feature_set(labeled_frame, tmp_path: Path) -> None:
    data = tmp_path / "small.parquet"
    labeled_frame.iloc[:300].to_parquet(data)
    report = tmp_path / "report"
    code = main(
        ["--data", str(data), "--model", "rf", "--preprocessing", "raw:thesis,scene:scene",
         "--no-density-split", "--tsne-rows", "0", "--report", str(report)]
    )  # fmt: skip
    assert code == 0
    with (report / "results.csv").open() as f:
        rows = {(r["features"], r["preprocessing"]) for r in csv.DictReader(f)}
    assert rows == {("raw", "thesis"), ("scene", "scene")}


@pytest.mark.parametrize(("features", "preset"), [("scene", "scene"), ("raw", "thesis")])
def test_the_default_preset_follows_the_features(
    labeled_frame, tmp_path: Path, features: str, preset: str
) -> None:
    """Without --preprocessing, scene features get the scene preset (the thesis's scaling,
    SMOTE and PCA cost them 0.18 accuracy in the issue's run) and raw ones the thesis's."""
    data = tmp_path / "small.parquet"
    labeled_frame.iloc[:300].to_parquet(data)
    report = tmp_path / "report"
    code = main(
        ["--data", str(data), "--features", features, "--model", "rf", "--no-density-split",
         "--tsne-rows", "0", "--report", str(report)]
    )  # fmt: skip
    assert code == 0
    with (report / "results.csv").open() as f:
        assert {r["preprocessing"] for r in csv.DictReader(f)} == {preset}


def test_default_preset_is_in_the_help(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "raw:thesis,scene:scene" in " ".join(capsys.readouterr().out.split())


def test_a_fit_missing_the_coverage_target_says_so(labeled_frame, tmp_path: Path, capsys) -> None:
    """Labels that the features cannot predict (shuffled): no threshold answers 90 % with
    97 % agreement, and neither the output, the report nor the model file recommends one."""
    frame = labeled_frame.iloc[:400].copy()
    frame["action"] = np.random.default_rng(1).permutation(frame["action"].to_numpy())
    data, report, out = tmp_path / "noise.parquet", tmp_path / "report", tmp_path / "m.skops"
    frame.to_parquet(data)
    code = main(
        ["--data", str(data), "--features", "scene", "--model", "rf", "--no-density-split",
         "--tsne-rows", "0", "--report", str(report), "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    printed = capsys.readouterr().out
    assert "coverage target NOT reached" in printed
    assert "no surrogate_min_confidence recommended (coverage target not reached)" in printed
    text = (report / "report.md").read_text()
    assert "**No threshold is recommended** — coverage target NOT reached" in text
    meta = load(out).meta
    assert meta["recommended_min_confidence"] is None
    assert json.loads((report / "recommendation.json").read_text())["threshold"] is None
    assert "NOT reached" in meta["coverage_summary"]


def test_an_svc_over_its_row_cap_says_how_many_rows_it_was_fitted_on(
    labeled_parquet: Path, labeled_frame, tmp_path: Path
) -> None:
    """An SVC fits on a random subsample of ``--svc-max-rows`` rows: the model file says so,
    refitted or not, and its data hash is of those rows."""
    common = ["--data", str(labeled_parquet), "--features", "scene", "--model", "svc",
              "--preprocessing", "scene", "--no-density-split", "--tsne-rows", "0",
              "--svc-max-rows", "150"]  # fmt: skip
    assert len(labeled_frame) > 300
    assert main([*common, "--out", str(tmp_path / "all.skops")]) == 0
    assert main([*common, "--no-refit", "--out", str(tmp_path / "scored.skops")]) == 0
    refitted, scored = load(tmp_path / "all.skops"), load(tmp_path / "scored.skops")
    assert refitted.meta["train_rows"] == scored.meta["train_rows"] == 150
    assert refitted.meta["refit"] is True and scored.meta["refit"] is False
    assert refitted.meta["data_sha256"] != scored.meta["data_sha256"]  # other rows of 150
