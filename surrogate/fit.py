"""``python -m surrogate.fit``: fit the thesis's models on a labeled dataset, report, save one.

For every feature set × preprocessing × model it fits on the training episodes and scores on
two held-out sets:

* ``episodes`` — a fifth of the episodes, drawn at random (no episode on both sides);
* ``density`` — every episode whose traffic density lies in ``--holdout-density`` (by default
  the densest fifth of the range in the data), fitted on the others: does it generalize to
  heavier traffic than it saw?

The report directory gets ``report.md`` (the table beside the thesis's own figures),
``results.csv``, one confusion-matrix PNG per fit, ``tsne.png`` (raw and scene features side by
side), and for the saved model ``reliability.png`` and the coverage table: for each confidence
threshold, the share of held-out requests it answers and its agreement with the teacher there.

Each feature set gets the preprocessing preset that suits it unless ``--preprocessing`` says
otherwise: the thesis's steps on raw features, the ``scene`` preset on scene features.

The saved model (``--out``) is the best of the ``--serve-features`` fits by macro-F1 on held-out
episodes; its file carries the metadata the oracle checks (see
:mod:`oracle_service.surrogate_model`) and the threshold the coverage table recommends, if any
(see :mod:`surrogate.coverage`: none when no threshold meets the coverage target, and the output
and the report say so).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sklearn.metrics import (
    accuracy_score,
    balanced_accuracy_score,
    confusion_matrix,
    f1_score,
    recall_score,
)
from sklearn.model_selection import GroupShuffleSplit
from tqdm import tqdm

from oracle_service import surrogate_model
from oracle_service.schemas import Action
from surrogate import features as sf
from surrogate.coverage import Recommendation, coverage_table, recommend
from surrogate.errors import SurrogateError
from surrogate.pipeline import MODELS, SCENE, THESIS, Preprocessing, build_pipeline, encode

ACTIONS = [a.name for a in Action]
PRESETS = {"thesis": THESIS, "scene": SCENE}
#: The default ``--preprocessing``: each feature set with the preset that suits it.
DEFAULT_PREPROCESSING = "raw:thesis,scene:scene"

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


@dataclass
class Split:
    name: str
    train: np.ndarray  # row indices
    test: np.ndarray
    note: str


@dataclass
class Fit:
    features: str
    preprocessing: str
    model: str
    split: str
    scores: dict[str, Any]
    seconds: float
    proba: np.ndarray  # held-out class probabilities
    y_true: np.ndarray  # held-out teacher labels
    classes: list[int] = field(default_factory=list)
    pipeline: Any = None


def make_splits(
    frame: pd.DataFrame, test_size: float, density: tuple[float, float] | None, seed: int
) -> list[Split]:
    groups = frame["episode"].to_numpy()
    splitter = GroupShuffleSplit(n_splits=1, test_size=test_size, random_state=seed)
    train, test = next(splitter.split(np.zeros(len(frame)), groups=groups))
    splits = [
        Split(
            "episodes",
            train,
            test,
            f"{len(np.unique(groups[test]))} of {len(np.unique(groups))} episodes held out",
        )
    ]
    dens = frame["vehicles_density"].to_numpy()
    if density is None:
        low, high = float(dens.min()), float(dens.max())
        density = (low + 0.8 * (high - low), high)
    inside = (dens >= density[0]) & (dens <= density[1])
    if inside.any() and (~inside).any():
        splits.append(
            Split(
                "density",
                np.flatnonzero(~inside),
                np.flatnonzero(inside),
                f"trained on density outside [{density[0]:.2f}, {density[1]:.2f}], "
                f"tested inside ({int(inside.sum())} rows)",
            )
        )
    return splits


def scores(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, Any]:
    labels = list(range(len(ACTIONS)))
    recall = recall_score(y_true, y_pred, labels=labels, average=None, zero_division=0)
    present = [a for a in labels if (y_true == a).any()]
    return {
        "accuracy": float(accuracy_score(y_true, y_pred)),
        "macro_f1": float(
            f1_score(y_true, y_pred, labels=present, average="macro", zero_division=0)
        ),
        "balanced_accuracy": float(balanced_accuracy_score(y_true, y_pred)),
        "recall": {ACTIONS[a]: float(recall[a]) for a in labels},
        "support": {ACTIONS[a]: int((y_true == a).sum()) for a in labels},
    }


def fit_one(
    X: np.ndarray,
    y: np.ndarray,
    split: Split,
    features: str,
    preset: str,
    model: str,
    seed: int,
    n_jobs: int,
    svc_max_rows: int,
    presets: dict[str, Preprocessing] = PRESETS,
) -> Fit:
    start = time.perf_counter()
    train = split.train
    if model == "svc" and len(train) > svc_max_rows:  # SVC fits in O(n²): a stratified-enough
        rng = np.random.default_rng(seed)  # random subsample keeps it to minutes
        train = np.sort(rng.choice(train, svc_max_rows, replace=False))
    y_enc, classes = encode(y[train])
    pipeline = build_pipeline(model, features, presets[preset], seed=seed, n_jobs=n_jobs)
    if "resample" in pipeline.named_steps and presets[preset].resample == "smote":
        smallest = int(np.bincount(y_enc).min())
        if smallest < 2:  # SMOTE interpolates between two samples of a class at least
            from imblearn.over_sampling import RandomOverSampler

            pipeline.set_params(resample=RandomOverSampler(random_state=seed))
        else:
            pipeline.set_params(resample__k_neighbors=min(5, smallest - 1))
    pipeline.fit(X[train], y_enc)
    proba = pipeline.predict_proba(X[split.test])
    y_pred = np.asarray(classes)[np.argmax(proba, axis=1)]
    result = scores(y[split.test], y_pred)
    if "pca" in pipeline.named_steps:
        result["pca_components"] = int(pipeline.named_steps["pca"].n_components_)
        result["pca_variance"] = float(pipeline.named_steps["pca"].explained_variance_ratio_.sum())
    return Fit(
        features=features,
        preprocessing=preset,
        model=model,
        split=split.name,
        scores=result,
        seconds=time.perf_counter() - start,
        pipeline=pipeline,
        proba=proba,
        y_true=y[split.test],
        classes=classes,
    )


# --- plots --------------------------------------------------------------------------------------


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_confusion(fit: Fit, path: Path) -> None:
    plt = _plt()
    pred = np.asarray(fit.classes)[np.argmax(fit.proba, axis=1)]
    matrix = confusion_matrix(fit.y_true, pred, labels=range(len(ACTIONS)))
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    shares = matrix / np.maximum(matrix.sum(axis=1, keepdims=True), 1)
    ax.imshow(shares, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(ACTIONS)):
        for j in range(len(ACTIONS)):
            ax.text(j, i, str(matrix[i, j]), ha="center", va="center",
                    color="white" if shares[i, j] > 0.6 else "black", fontsize=8)  # fmt: skip
    ax.set_xticks(range(len(ACTIONS)), ACTIONS, rotation=30, fontsize=8)
    ax.set_yticks(range(len(ACTIONS)), ACTIONS, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("teacher")
    s = fit.scores
    ax.set_title(
        f"{fit.model} · {fit.features} · {fit.preprocessing}\n"
        f"acc {s['accuracy']:.3f} · macro-F1 {s['macro_f1']:.3f}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_tsne(
    matrices: dict[str, np.ndarray], y: np.ndarray, path: Path, rows: int, seed: int
) -> None:
    from sklearn.manifold import TSNE
    from sklearn.preprocessing import StandardScaler

    plt = _plt()
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(y), min(rows, len(y)), replace=False)
    fig, axes = plt.subplots(1, len(matrices), figsize=(5.5 * len(matrices), 5))
    axes = np.atleast_1d(axes)
    for ax, (name, X) in zip(axes, matrices.items(), strict=True):
        Z = StandardScaler().fit_transform(X[pick])
        Z = Z[:, np.nanstd(Z, axis=0) > 0]
        emb = TSNE(n_components=2, init="pca", random_state=seed, perplexity=30).fit_transform(Z)
        for a, label in enumerate(ACTIONS):
            m = y[pick] == a
            ax.scatter(emb[m, 0], emb[m, 1], s=4, label=label, alpha=0.7)
        ax.set_title(f"t-SNE of the {name} features ({len(pick)} rows)")
        ax.set_xticks([])
        ax.set_yticks([])
    axes[-1].legend(markerscale=3, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_reliability(fit: Fit, path: Path) -> None:
    plt = _plt()
    top = fit.proba.max(axis=1)
    correct = np.asarray(fit.classes)[np.argmax(fit.proba, axis=1)] == fit.y_true
    edges = np.linspace(0.0, 1.0, 11)
    which = np.clip(np.digitize(top, edges) - 1, 0, 9)
    centres, accuracy, counts = [], [], []
    for b in range(10):
        m = which == b
        if m.any():
            centres.append(float(top[m].mean()))
            accuracy.append(float(correct[m].mean()))
            counts.append(int(m.sum()))
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(5, 6), sharex=True, height_ratios=(3, 1))
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfectly calibrated")
    ax.plot(centres, accuracy, "o-", label="surrogate")
    ax.set_ylabel("agreement with the teacher")
    ax.set_title(f"reliability: {fit.model} on {fit.features} features (held-out episodes)")
    ax.legend(fontsize=8)
    bx.bar(edges[:-1] + 0.05, np.bincount(which, minlength=10), width=0.09)
    bx.set_xlabel("top class probability")
    bx.set_ylabel("requests")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --- report -------------------------------------------------------------------------------------


def write_report(
    report: Path,
    fits: list[Fit],
    splits: list[Split],
    served: Fit | None,
    coverage: list[dict[str, float]],
    recommendation: Recommendation,
    data_path: Path,
    frame: pd.DataFrame,
    presets: dict[str, Preprocessing] = PRESETS,
) -> None:
    thesis = confusion_scores(THESIS_RF_CONFUSION)
    lines = [
        "# Surrogate report",
        "",
        f"Data: `{data_path}` — {len(frame)} rows, {frame['episode'].nunique()} episodes, "
        f"labels {frame['label'].value_counts().to_dict() if 'label' in frame else '?'}.",
        "",
        *[f"- split `{s.name}`: {s.note}" for s in splits],
        "",
        "Preprocessing presets: "
        + "; ".join(f"`{k}` = {v.describe()}" for k, v in presets.items()),
        "",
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
    lines += [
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
        best = max(
            (
                f
                for f in fits
                if f.features == "scene" and f.model == model and f.split == "episodes"
            ),
            key=lambda f: f.scores["macro_f1"],
            default=None,
        )
        lines.append(
            f"| {model} | {acc:.2f} | "
            + (
                f"{100 * raw.scores['accuracy']:.2f} (F1 {raw.scores['macro_f1']:.3f})"
                if raw
                else "—"
            )
            + " | "
            + (
                f"{100 * best.scores['accuracy']:.2f} "
                f"(F1 {best.scores['macro_f1']:.3f}, {best.preprocessing})"
                if best
                else "—"
            )
            + " |"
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
    if served is not None:
        lines += [
            f"## Served model: {served.model} on {served.features} features "
            f"({served.preprocessing})",
            "",
            f"Held-out episodes: macro-F1 {served.scores['macro_f1']:.3f}, accuracy "
            f"{served.scores['accuracy']:.3f}. Reliability diagram: `reliability.png`.",
            "",
            "| threshold | answered | agreement with the teacher |",
            "|---|---|---|",
            *[
                f"| {r['threshold']:.2f} | {100 * r['answered']:.1f}% "
                f"| {100 * r['agreement']:.2f}% |"
                for r in coverage
            ],
            "",
            (
                f"Recommended `surrogate_min_confidence`: **{recommendation.threshold:.2f}** "
                f"— {recommendation.summary}."
                if recommendation.threshold is not None
                else f"**No threshold is recommended** — {recommendation.summary}."
            ),
            "",
        ]
    (report / "report.md").write_text("\n".join(lines))
    with (report / "results.csv").open("w", newline="") as out:
        writer = csv.writer(out)
        writer.writerow(
            [
                "features",
                "preprocessing",
                "model",
                "split",
                "accuracy",
                "macro_f1",
                "balanced_accuracy",
                *[f"recall_{a}" for a in ACTIONS],
                "fit_seconds",
            ]
        )
        for f in fits:
            s = f.scores
            writer.writerow(
                [
                    f.features,
                    f.preprocessing,
                    f.model,
                    f.split,
                    s["accuracy"],
                    s["macro_f1"],
                    s["balanced_accuracy"],
                    *[s["recall"][a] for a in ACTIONS],
                    round(f.seconds, 1),
                ]
            )


def _find(fits: list[Fit], features: str, preset: str, model: str, split: str) -> Fit | None:
    for f in fits:
        if (f.features, f.preprocessing, f.model, f.split) == (features, preset, model, split):
            return f
    return None


# --- command line -------------------------------------------------------------------------------


def _density(text: str) -> tuple[float, float]:
    low, high = (float(v) for v in text.replace(",", " ").split())
    return low, high


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m surrogate.fit",
        description="Fit the thesis's models on a labeled dataset, report, save the best.",
    )
    p.add_argument("--data", type=Path, required=True, help="Parquet from surrogate.dataset")
    p.add_argument("--features", choices=("raw", "scene", "both"), default="both")
    p.add_argument("--model", choices=(*MODELS, "all"), default="all")
    p.add_argument(
        "--preprocessing",
        default=None,
        help="comma list of presets: thesis (all steps: one-hot, drop constant, scale, SMOTE, "
        "PCA 0.98) and scene (one-hot, drop constant; no scaling, resampling or PCA); "
        "FEATURES:PRESET applies one to one feature set only. Default: the preset that suits "
        f"each feature set, {DEFAULT_PREPROCESSING}",
    )
    p.add_argument("--resample", choices=("none", "down", "smote"), default=None,
                   help="override the presets' resampling")  # fmt: skip
    p.add_argument(
        "--pca", default=None, help="override the presets' PCA: a variance share or 'none'"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="save the served model here (a .skops file)"
    )
    p.add_argument("--report", type=Path, default=None, help="directory for the report")
    p.add_argument("--serve-features", choices=("raw", "scene"), default="scene")
    p.add_argument("--serve-model", choices=MODELS, default=None,
                   help="the model to save (default: the best by held-out macro-F1)")  # fmt: skip
    p.add_argument("--test-size", type=float, default=0.2)
    p.add_argument("--holdout-density", type=_density, default=None, metavar="LOW,HIGH")
    p.add_argument("--no-density-split", action="store_true")
    p.add_argument("--svc-max-rows", type=int, default=6000)
    p.add_argument("--tsne-rows", type=int, default=2000, help="0: no t-SNE plot")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-jobs", type=int, default=1)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    # OpenMP pools (t-SNE, XGBoost) that wait for busy cores made t-SNE 50x slower on this
    # 2-core box: use as many threads as --n-jobs says, no more.
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=max(args.n_jobs, 1)):
        return _main(args)


def _main(args: argparse.Namespace) -> int:
    # "thesis,scene" applies each preset to every feature set; "raw:thesis,scene:scene" pairs.
    pairs: list[tuple[str | None, str]] = []
    spec = DEFAULT_PREPROCESSING if args.preprocessing is None else args.preprocessing
    for item in (part.strip() for part in spec.split(",")):
        if item:
            only, _, name = item.rpartition(":")
            pairs.append((only or None, name))
    unknown = [name for _, name in pairs if name not in PRESETS]
    unknown += [only for only, _ in pairs if only not in (None, "raw", "scene")]
    if unknown or not pairs:
        print(
            f"error: unknown preprocessing preset(s) {unknown}; known: {', '.join(PRESETS)} "
            "(optionally as FEATURES:PRESET)",
            file=sys.stderr,
        )
        return 2
    presets = dict(PRESETS)  # the overrides apply to this run only
    for name in {name for _, name in pairs}:
        overrides: dict[str, Any] = {}
        if args.resample is not None:
            overrides["resample"] = args.resample
        if args.pca is not None:
            overrides["pca"] = None if args.pca == "none" else float(args.pca)
        if overrides:
            presets[name] = Preprocessing(**{**presets[name].__dict__, **overrides})
    try:
        frame = sf.load(args.data)
    except SurrogateError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    feature_sets = ["raw", "scene"] if args.features == "both" else [args.features]
    models = list(MODELS) if args.model == "all" else [args.model]
    y = frame["action"].to_numpy(dtype=np.int64)
    matrices = {name: sf.matrix(frame, name) for name in feature_sets}
    splits = make_splits(frame, args.test_size, args.holdout_density, args.seed)
    if args.no_density_split:
        splits = splits[:1]
    if args.report:
        args.report.mkdir(parents=True, exist_ok=True)

    jobs = [
        (f, p, m, s)
        for f in feature_sets
        for only, p in pairs
        if only in (None, f)
        for m in models
        for s in splits
    ]
    fits: list[Fit] = []
    bar = tqdm(jobs, desc="fits", unit="fit", file=sys.stderr)
    for features, preset, model, split in bar:
        bar.set_postfix_str(f"{model}·{features}·{preset}·{split.name}")
        fit = fit_one(
            matrices[features],
            y,
            split,
            features,
            preset,
            model,
            args.seed,
            args.n_jobs,
            args.svc_max_rows,
            presets,
        )
        fits.append(fit)
        tqdm.write(
            f"{features:5s} {preset:6s} {model:6s} {split.name:8s} "
            f"acc {fit.scores['accuracy']:.3f} macro-F1 {fit.scores['macro_f1']:.3f} "
            f"({fit.seconds:.0f} s)",
            file=sys.stderr,
        )
        if args.report and split.name == "episodes":
            plot_confusion(fit, args.report / f"confusion-{features}-{preset}-{model}.png")
        if split.name != "episodes" and not (args.out and fit.features == args.serve_features):
            fit.pipeline = None  # free memory; only held-out-episode fits may be served

    candidates = [
        f for f in fits
        if f.split == "episodes" and f.features == args.serve_features
        and (args.serve_model is None or f.model == args.serve_model)
    ]  # fmt: skip
    served = max(candidates, key=lambda f: f.scores["macro_f1"], default=None)
    coverage: list[dict[str, float]] = []
    recommendation = Recommendation(None, "no model to recommend a threshold for")
    if served is not None:
        coverage = coverage_table(served.proba, served.y_true, served.classes)
        recommendation = recommend(coverage)
        print(f"{served.model} on {served.features} features: {recommendation.summary}")
    threshold = recommendation.threshold
    if args.report:
        if args.tsne_rows > 0:
            plot_tsne(matrices, y, args.report / "tsne.png", args.tsne_rows, args.seed)
        if served is not None:
            plot_reliability(served, args.report / "reliability.png")
        write_report(
            args.report, fits, splits, served, coverage, recommendation, args.data, frame, presets
        )
        (args.report / "coverage.json").write_text(json.dumps(coverage, indent=1))
    if args.out:
        if served is None:
            print(f"error: no {args.serve_features} fit to save", file=sys.stderr)
            return 2
        meta = {
            "feature_set": served.features,
            "model": served.model,
            "preprocessing": presets[served.preprocessing].describe(),
            "classes": served.classes,
            "envs": ["highway"],
            "data_sha256": surrogate_model.data_hash(
                frame["observation"].iloc[splits[0].train].tolist(), y[splits[0].train].tolist()
            ),
            "data_path": str(args.data),
            "train_rows": len(splits[0].train),
            "teacher": sorted(frame["source"].unique().tolist()) if "source" in frame else None,
            "scores": served.scores,
            "coverage": coverage,
            "recommended_min_confidence": threshold,
            "coverage_summary": recommendation.summary,
        }
        path = surrogate_model.save(args.out, served.pipeline, meta)
        size = path.stat().st_size / 1e6
        print(
            f"saved {served.model} on {served.features} features -> {path} ({size:.1f} MB); "
            f"held-out macro-F1 {served.scores['macro_f1']:.3f}; "
            + (
                f"recommended surrogate_min_confidence {threshold:.2f}"
                if threshold is not None
                else "no surrogate_min_confidence recommended (coverage target not reached)"
            )
        )
    if args.report:
        print(f"report -> {args.report / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
