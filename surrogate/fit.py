"""``python -m surrogate.fit``: fit the thesis's models on a labeled dataset, report, save one.

For every feature set × preprocessing × model it fits on the training episodes and scores on
two held-out sets (:mod:`surrogate.fitting`): ``episodes``, a fifth of the episodes drawn at
random, and ``density``, the episodes whose traffic density lies in ``--holdout-density`` (by
default the densest fifth of the range in the data), fitted on the others.

Each feature set gets the preprocessing preset that suits it unless ``--preprocessing`` says
otherwise: the thesis's steps on raw features, the ``scene`` preset on scene features.

The report directory gets ``report.md`` (the table beside the thesis's own figures),
``results.csv``, one confusion-matrix PNG per fit, ``tsne.png`` (raw and scene features side by
side), and for the saved model ``reliability.png`` and the coverage table: for each confidence
threshold, the share of held-out requests it answers and its agreement with the teacher there
(:mod:`surrogate.report`, :mod:`surrogate.plots`).

The saved model (``--out``) is the best of the ``--serve-features`` fits by macro-F1 on held-out
episodes, fitted again on every row (the held-out episodes too) once it is chosen, as
scikit-learn's searches refit their best estimator (``--no-refit`` saves the fit that was
scored). Its scores, coverage table and threshold are the held-out ones of the scored fit: an
estimate for the refitted model, which has seen a quarter more rows. Its file carries the
metadata the oracle checks (see :mod:`oracle_service.surrogate_model`) and the threshold the
coverage table recommends, if any (see :mod:`surrogate.coverage`: none when no threshold meets
the coverage target, and the output and the report say so).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
from tqdm import tqdm

from common.cli import add_arguments, from_args, option
from common.files import write_atomically
from oracle_service import surrogate_model
from surrogate import features as sf
from surrogate.coverage import Recommendation, Row, coverage_table, recommend
from surrogate.errors import SurrogateError
from surrogate.fitting import PRESETS, Fit, FitSpec, Split, fit_one, fit_pipeline, make_splits
from surrogate.pipeline import MODELS, Model, Preprocessing, Resampler
from surrogate.plots import plot_confusion, plot_reliability, plot_tsne
from surrogate.report import write_report

#: In the report folder: the served model's recommended ``surrogate_min_confidence``, as
#: ``{"threshold": <number or null>, "summary": <one sentence>}`` (the model file holds it too).
RECOMMENDATION = "recommendation.json"

#: The default ``--preprocessing``: each feature set with the preset that suits it.
DEFAULT_PREPROCESSING = "raw:thesis,scene:scene"


FeatureSet = Literal["raw", "scene"]


def _density(text: str) -> tuple[float, float]:
    low, high = (float(v) for v in text.replace(",", " ").split())
    return low, high


def shown(text: str) -> dict[str, Any]:
    """How the default of an option that is unset by default reads in ``--help``."""
    return {"show": lambda _: text}


@dataclass(frozen=True)
class FitOptions:
    """The options of ``python -m surrogate.fit``."""

    data: Path = field(
        metadata=option("the labeled Parquet of surrogate.dataset; required", **shown("none"))
    )
    features: Literal[FeatureSet, "both"] = "both"  # the feature sets to fit on
    model: Literal[Model, "all"] = "all"  # the model to fit, or all of them
    preprocessing: str | None = field(
        default=None,
        metadata=option(
            "comma list of presets: thesis (all steps: one-hot, drop constant, scale, SMOTE, "
            "PCA 0.98) and scene (one-hot, drop constant; no scaling, resampling or PCA); "
            "FEATURES:PRESET applies one to one feature set only",
            **shown(f"the preset that suits each feature set, {DEFAULT_PREPROCESSING}"),
        ),
    )
    resample: Resampler | None = field(
        default=None, metadata=option("override the presets' resampling", **shown("theirs"))
    )
    pca: str | None = field(
        default=None,
        metadata=option("override the presets' PCA: a variance share or 'none'", **shown("theirs")),
    )
    out: Path | None = field(
        default=None,
        metadata=option("save the served model here (a .skops file)", **shown("not saved")),
    )
    report: Path | None = field(
        default=None, metadata=option("directory for the report", **shown("no report"))
    )
    serve_features: FeatureSet = "scene"  # the feature set of the model to save
    serve_model: Model | None = field(
        default=None,
        metadata=option("the model to save", **shown("the best by held-out macro-F1")),
    )
    test_size: float = 0.2  # the share of the episodes held out
    holdout_density: tuple[float, float] | None = field(
        default=None,
        metadata=option(
            "the traffic densities held out (fitted on the others)",
            parse=_density,
            metavar="LOW,HIGH",
            **shown("the densest fifth of the range in the data"),
        ),
    )
    density_split: bool = True  # also score on the held-out densities
    refit: bool = True  # save the chosen fit fitted again on every row, held-out episodes too
    svc_max_rows: int = 6000  # the SVC fits on at most this many training rows
    tsne_rows: int = 2000  # rows in the t-SNE plot; 0: no t-SNE plot
    seed: int = 0  # of the splits, the resampling and the models
    n_jobs: int = 1  # parallel jobs (and threads) of the fits


def require(parser: argparse.ArgumentParser, namespace: argparse.Namespace, *flags: str) -> None:
    """Exit with argparse's own usage error when one of ``flags`` was not given."""
    missing = [f for f in flags if getattr(namespace, f[2:].replace("-", "_")) is None]
    if missing:
        parser.error(f"the following arguments are required: {', '.join(missing)}")


def build_parser() -> argparse.ArgumentParser:
    """The command line: the fields of :class:`FitOptions`."""
    p = argparse.ArgumentParser(
        prog="python -m surrogate.fit",
        description="Fit the thesis's models on a labeled dataset, report, save the best.",
    )
    add_arguments(p, FitOptions)
    return p


def parse_args(argv: list[str] | None = None) -> FitOptions:
    parser = build_parser()
    namespace = parser.parse_args(argv)
    require(parser, namespace, "--data")
    return from_args(FitOptions, namespace)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    # OpenMP pools (t-SNE, XGBoost) that wait for busy cores made t-SNE 50x slower on this
    # 2-core box: use as many threads as --n-jobs says, no more.
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=max(args.n_jobs, 1)):
        return _main(args)


@dataclass
class Data:
    """The dataset as the fits see it: the rows, the labels, a matrix per feature set, the
    held-out splits."""

    frame: pd.DataFrame
    y: np.ndarray
    matrices: dict[str, np.ndarray]
    splits: list[Split]


def _main(args: FitOptions) -> int:
    feature_sets = ["raw", "scene"] if args.features == "both" else [args.features]
    try:
        pairs, presets = _presets(args)
        frame = sf.load(args.data)
        matrices = {name: sf.matrix(frame, name) for name in feature_sets}
    except (ValueError, SurrogateError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    splits = make_splits(frame, args.test_size, args.holdout_density, args.seed)
    data = Data(
        frame=frame,
        y=frame["action"].to_numpy(dtype=np.int64),
        matrices=matrices,
        splits=splits if args.density_split else splits[:1],
    )
    if args.report:
        args.report.mkdir(parents=True, exist_ok=True)
    fits = _fit_all(args, data, pairs, presets)
    candidates = [
        f for f in fits
        if f.split == "episodes" and f.features == args.serve_features
        and (args.serve_model is None or f.model == args.serve_model)
    ]  # fmt: skip
    served = max(candidates, key=lambda f: f.scores["macro_f1"], default=None)
    coverage: list[Row] = []
    recommendation = Recommendation(None, "no model to recommend a threshold for")
    if served is not None:
        coverage = coverage_table(served.proba, served.y_true, served.classes)
        recommendation = recommend(coverage)
        print(f"{served.model} on {served.features} features: {recommendation.summary}")
    if args.report:
        if args.tsne_rows > 0:
            plot_tsne(data.matrices, data.y, args.report / "tsne.png", args.tsne_rows, args.seed)
        if served is not None:
            plot_reliability(served, args.report / "reliability.png")
        write_report(args.report, fits, data.splits, served, coverage, recommendation,
                     args.data, frame, presets)  # fmt: skip
        (args.report / "coverage.json").write_text(json.dumps(coverage, indent=1))
        # What a caller that runs this command (the study, the demo) reads of the served model.
        write_atomically(args.report / RECOMMENDATION, json.dumps(asdict(recommendation), indent=1))
    if args.out:
        if served is None:
            print(f"error: no {args.serve_features} fit to save", file=sys.stderr)
            return 2
        _save(args.out, args, data, served, presets[served.preprocessing], coverage,
              recommendation)  # fmt: skip
    if args.report:
        print(f"report -> {args.report / 'report.md'}")
    return 0


def _presets(
    args: FitOptions,
) -> tuple[list[tuple[str | None, str]], dict[str, Preprocessing]]:
    """The (feature set or ``None`` for all, preset) pairs of ``--preprocessing`` and the
    presets with this run's ``--resample``/``--pca`` overrides. ``ValueError`` names a bad one.

    ``thesis,scene`` applies each preset to every feature set; ``raw:thesis,scene:scene`` pairs.
    """
    pairs: list[tuple[str | None, str]] = []
    spec = DEFAULT_PREPROCESSING if args.preprocessing is None else args.preprocessing
    for item in (part.strip() for part in spec.split(",")):
        if item:
            only, _, name = item.rpartition(":")
            pairs.append((only or None, name))
    unknown = [name for _, name in pairs if name not in PRESETS]
    unknown += [only for only, _ in pairs if only not in (None, "raw", "scene")]
    if unknown or not pairs:
        raise ValueError(
            f"unknown preprocessing preset(s) {unknown}; known: {', '.join(PRESETS)} "
            "(optionally as FEATURES:PRESET)"
        )
    overrides: dict[str, Any] = {}
    if args.resample is not None:
        overrides["resample"] = args.resample
    if args.pca is not None:
        overrides["pca"] = None if args.pca == "none" else float(args.pca)
    used = {name for _, name in pairs}
    presets = {  # the overrides apply to this run's presets only
        name: Preprocessing(**{**preset.__dict__, **overrides}) if name in used else preset
        for name, preset in PRESETS.items()
    }
    return pairs, presets


def _fit_all(
    args: FitOptions,
    data: Data,
    pairs: list[tuple[str | None, str]],
    presets: dict[str, Preprocessing],
) -> list[Fit]:
    """Every feature set × preset × model × split, with a progress bar and a line per fit."""
    models = list(MODELS) if args.model == "all" else [args.model]
    jobs = [
        (f, p, m, s)
        for f in data.matrices
        for only, p in pairs
        if only in (None, f)
        for m in models
        for s in data.splits
    ]
    fits: list[Fit] = []
    bar = tqdm(jobs, desc="fits", unit="fit", file=sys.stderr)
    for features, preset, model, split in bar:
        bar.set_postfix_str(f"{model}·{features}·{preset}·{split.name}")
        spec = FitSpec(features, preset, model, args.seed, args.n_jobs, args.svc_max_rows, presets)
        fit = fit_one(data.matrices[features], data.y, split, spec)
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
    return fits


def _save(
    out: Path,
    args: FitOptions,
    data: Data,
    served: Fit,
    preset: Preprocessing,
    coverage: list[Row],
    recommendation: Recommendation,
) -> None:
    """Write the served model with its metadata to ``out`` (``--out``) and say so: with
    ``--refit``, fitted again on every row (its scores stay those of ``served``, held out)."""
    frame = data.frame
    pipeline, classes = served.pipeline, served.classes
    # The rows the saved pipeline was fitted on (an SVC's subsample of them, if it took one).
    train = served.fitted if served.fitted is not None else data.splits[0].train
    if args.refit:  # not scored: its scores are the held-out fit's
        spec = FitSpec(served.features, served.preprocessing, served.model, args.seed,
                       args.n_jobs, args.svc_max_rows, {served.preprocessing: preset})  # fmt: skip
        pipeline, classes, train = fit_pipeline(
            data.matrices[served.features], data.y, np.arange(len(frame)), spec
        )
    meta = {
        "feature_set": served.features,
        "model": served.model,
        "preprocessing": preset.describe(),
        "classes": classes,
        "envs": ["highway"],
        "data_sha256": surrogate_model.data_hash(
            frame["observation"].iloc[train].tolist(), data.y[train].tolist()
        ),
        "data_path": str(args.data),
        "train_rows": len(train),  # the rows fitted on
        "refit": bool(args.refit),  # fitted on every row; "scores" are the held-out fit's
        "teacher": sorted(frame["source"].unique().tolist()) if "source" in frame else None,
        "scores": served.scores,
        "coverage": coverage,
        "recommended_min_confidence": recommendation.threshold,
        "coverage_summary": recommendation.summary,
    }
    path = surrogate_model.save(out, pipeline, meta)
    threshold = recommendation.threshold
    print(
        f"saved {served.model} on {served.features} features, fitted on "
        f"{'every row' if args.refit else 'the training episodes'} ({len(train)}) -> {path} "
        f"({path.stat().st_size / 1e6:.1f} MB); held-out macro-F1 "
        f"{served.scores['macro_f1']:.3f}; "
        + (
            f"recommended surrogate_min_confidence {threshold:.2f}"
            if threshold is not None
            else "no surrogate_min_confidence recommended (coverage target not reached)"
        )
    )


if __name__ == "__main__":
    raise SystemExit(main())
