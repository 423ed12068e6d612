"""The fit's report: ``report.md`` (every fit's scores, beside the thesis's own figures, and the
served model's coverage) and ``results.csv`` (one row per fit). Numbers come from
:mod:`surrogate.fitting` and :mod:`surrogate.coverage`; this module only writes them down."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pandas as pd

from surrogate.coverage import Recommendation, Row
from surrogate.fitting import ACTIONS, Fit, Split
from surrogate.pipeline import Preprocessing

# The thesis's own results (its "Model Accuracy" table and its random forest's confusion matrix,
# rows true class, columns predicted, in its label order).
THESIS_ACCURACY = {"rf": 53.78, "xgb": 40.29, "voting": 42.33, "mlp": 29.00, "svc": 28.00}
THESIS_RF_CONFUSION = np.array(
    [
        [10, 4, 0, 0, 25],
        [1, 130, 2, 0, 64],
        [0, 25, 5, 0, 32],
        [0, 7, 0, 0, 0],
        [9, 55, 2, 0, 118],
    ]
)


def confusion_scores(matrix: np.ndarray) -> dict[str, float]:
    """Accuracy and macro-F1 of a confusion matrix (rows true, columns predicted)."""
    tp = np.diag(matrix).astype(float)
    precision = np.divide(tp, matrix.sum(axis=0), out=np.zeros_like(tp), where=matrix.sum(0) > 0)
    recall = np.divide(tp, matrix.sum(axis=1), out=np.zeros_like(tp), where=matrix.sum(1) > 0)
    denom = precision + recall
    f1 = np.divide(2 * precision * recall, denom, out=np.zeros_like(tp), where=denom > 0)
    return {"accuracy": float(tp.sum() / matrix.sum()), "macro_f1": float(f1.mean())}


def write_report(
    report: Path,
    fits: list[Fit],
    splits: list[Split],
    served: Fit | None,
    coverage: list[Row],
    recommendation: Recommendation,
    data_path: Path,
    frame: pd.DataFrame,
    presets: dict[str, Preprocessing],
) -> None:
    """``report.md`` and ``results.csv`` in the folder ``report``."""
    lines = [
        *_header(splits, data_path, frame, presets),
        *_results_table(fits),
        *_beside_thesis(fits),
    ]
    if served is not None:
        lines += _served(served, coverage, recommendation)
    (report / "report.md").write_text("\n".join(lines))
    write_results_csv(report / "results.csv", fits)


def _header(
    splits: list[Split], data_path: Path, frame: pd.DataFrame, presets: dict[str, Preprocessing]
) -> list[str]:
    labels = frame["label"].value_counts().to_dict() if "label" in frame else "?"
    return [
        "# Surrogate report",
        "",
        f"Data: `{data_path}` — {len(frame)} rows, {frame['episode'].nunique()} episodes, "
        f"labels {labels}.",
        "",
        *[f"- split `{s.name}`: {s.note}" for s in splits],
        "",
        "Preprocessing presets: "
        + "; ".join(f"`{k}` = {v.describe()}" for k, v in presets.items()),
        "",
    ]


def _results_table(fits: list[Fit]) -> list[str]:
    lines = [
        "| features | preprocessing | model | split | accuracy | macro-F1 | balanced acc | "
        + " | ".join(f"recall {a}" for a in ACTIONS)
        + " | fit s |",
        "|" + "---|" * (8 + len(ACTIONS)),
    ]
    for f in fits:
        s = f.scores
        lines.append(
            f"| {f.features} | {f.preprocessing} | {f.model} | {f.split} | {s['accuracy']:.3f} | "
            f"{s['macro_f1']:.3f} | {s['balanced_accuracy']:.3f} | "
            + " | ".join(f"{s['recall'][a]:.2f}" for a in ACTIONS)
            + f" | {f.seconds:.0f} |"
        )
    return lines


def _beside_thesis(fits: list[Fit]) -> list[str]:
    thesis = confusion_scores(THESIS_RF_CONFUSION)
    lines = [
        "",
        "## Beside the thesis",
        "",
        "The thesis fitted the same five models on 50 raw features of Claude-labeled data:",
        "",
        "| model | thesis accuracy % | here: raw, thesis preprocessing, episodes "
        "| here: scene, best |",
        "|---|---|---|---|",
    ]
    for model, acc in THESIS_ACCURACY.items():
        raw = _find(fits, "raw", "thesis", model, "episodes")
        scene = [f for f in fits if (f.features, f.model, f.split) == ("scene", model, "episodes")]
        best = max(scene, key=lambda f: f.scores["macro_f1"], default=None)
        lines.append(
            f"| {model} | {acc:.2f} | {_accuracy_cell(raw, False)} | {_accuracy_cell(best, True)} |"
        )
    lines += [
        "",
        f"The thesis's random-forest confusion matrix gives accuracy {thesis['accuracy']:.4f} and "
        f"macro-F1 {thesis['macro_f1']:.3f} (computed here from its printed matrix). Our labels "
        "come from this run's teacher, not from the thesis's Claude answers, so the comparison "
        "is of method, not of identical data.",
        "",
        "Confusion matrices: `confusion-<features>-<preprocessing>-<model>.png`; "
        "t-SNE: `tsne.png`.",
        "",
    ]
    return lines


def _accuracy_cell(fit: Fit | None, with_preset: bool) -> str:
    if fit is None:
        return "—"
    preset = f", {fit.preprocessing}" if with_preset else ""
    return f"{100 * fit.scores['accuracy']:.2f} (F1 {fit.scores['macro_f1']:.3f}{preset})"


def _served(served: Fit, coverage: list[Row], recommendation: Recommendation) -> list[str]:
    if recommendation.threshold is not None:
        verdict = (
            f"Recommended `surrogate_min_confidence`: **{recommendation.threshold:.2f}** "
            f"— {recommendation.summary}."
        )
    else:
        verdict = f"**No threshold is recommended** — {recommendation.summary}."
    return [
        f"## Served model: {served.model} on {served.features} features ({served.preprocessing})",
        "",
        f"Held-out episodes: macro-F1 {served.scores['macro_f1']:.3f}, accuracy "
        f"{served.scores['accuracy']:.3f}. Reliability diagram: `reliability.png`.",
        "",
        "| threshold | answered | agreement with the teacher |",
        "|---|---|---|",
        *[
            f"| {r['threshold']:.2f} | {100 * r['answered']:.1f}% | {100 * r['agreement']:.2f}% |"
            for r in coverage
        ],
        "",
        verdict,
        "",
    ]


def write_results_csv(path: Path, fits: list[Fit]) -> None:
    """One row per fit: its key, its scores, its per-class recall and its fit time."""
    with path.open("w", newline="") as out:
        writer = csv.writer(out)
        writer.writerow(
            ["features", "preprocessing", "model", "split", "accuracy", "macro_f1",
             "balanced_accuracy", *[f"recall_{a}" for a in ACTIONS], "fit_seconds"]
        )  # fmt: skip
        for f in fits:
            s = f.scores
            writer.writerow(
                [f.features, f.preprocessing, f.model, f.split, s["accuracy"], s["macro_f1"],
                 s["balanced_accuracy"], *[s["recall"][a] for a in ACTIONS], round(f.seconds, 1)]
            )  # fmt: skip


def _find(fits: list[Fit], features: str, preset: str, model: str, split: str) -> Fit | None:
    for f in fits:
        if (f.features, f.preprocessing, f.model, f.split) == (features, preset, model, split):
            return f
    return None
