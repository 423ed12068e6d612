"""The options of ``python -m surrogate.distill``: one dataclass, each field an option of its
command line (:mod:`common.cli`), which :class:`surrogate.distiller.Distiller` runs on."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

from common.cli import option
from oracle_service.distill import DistillationLog
from surrogate import refit
from surrogate.fit import FeatureSet, shown
from surrogate.pipeline import Model


def _threshold(text: str) -> str:
    if text != "auto":
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not 0.0 <= value <= 1.0:
            raise argparse.ArgumentTypeError(f"expected 'auto' or a number in [0, 1], got {text!r}")
    return text


@dataclass(frozen=True, kw_only=True)
class DistillOptions:
    """The options of ``python -m surrogate.distill``."""

    oracle_url: str | None = field(
        default=None,
        metadata=option("the oracle to follow and swap models into; required", **shown("none")),
    )
    admin_key: str | None = field(
        default=None,
        metadata=option("the oracle's admin key, for the swaps; required", env="ORACLE_ADMIN_KEY"),
    )
    api_key: str | None = field(
        default=None, metadata=option("the oracle's API key", env="ORACLE_API_KEY")
    )
    cache_dir: Path | None = field(
        default=None,
        metadata=option(
            "the oracle's cache directory, whose distill/llm-answers.jsonl is the log",
            **shown("unset: give it or --distill"),
        ),
    )
    distill: Path | None = field(
        default=None,
        metadata=option(
            "the distillation log itself", **shown("<cache dir>/distill/llm-answers.jsonl")
        ),
    )
    out_dir: Path | None = field(
        default=None,
        metadata=option(
            "the distiller's directory: state.json, decisions.jsonl, fits.log, models/ (the "
            "oracle loads models/ at the same path); required",
            **shown("none"),
        ),
    )
    data: Path | None = field(
        default=None,
        metadata=option(
            "labeled dataset (Parquet, any teacher) every fit starts from", **shown("none")
        ),
    )
    teacher: str | None = field(
        default=None,
        metadata=option(
            "fit on and score against this model's answers only", **shown("every model in the log")
        ),
    )
    every: int = 200  # [labels] refit once this many new labels of the teacher have arrived
    holdout: int | None = field(
        default=None,
        metadata=option(
            "[labels] the newest labels held out to score both models; below --every",
            **shown("a fifth of the new labels"),
        ),
    )
    min_confidence: str | None = field(
        default=None,
        metadata=option(
            "threshold to set with a swap: a number in [0, 1], or 'auto' for the new model's "
            "recommendation",
            parse=_threshold,
            **shown("keep the oracle's"),
        ),
    )
    add_to_chain: bool = True  # a swap adds the surrogate link (after cache) to a chain without it
    model: Model = "xgb"  # as surrogate.fit --model
    features: FeatureSet = "scene"  # the feature set to fit on and serve
    preprocessing: str | None = field(
        default=None,
        metadata=option(
            "as surrogate.fit --preprocessing", **shown("the preset that suits --features")
        ),
    )
    seed: int = 0  # as surrogate.fit --seed
    round_when_spent: bool = field(
        default=True,
        metadata=option(
            "run a round on fewer than --every new labels (at least a fifth of --every) when "
            "GET /budget says the LLM budget is spent and no call is in flight: no label comes "
            "until it is raised"
        ),
    )
    watch: bool = False  # keep following the log; without it, one round and exit
    poll: float = 5.0  # [s] between two looks at the log with --watch

    def __post_init__(self) -> None:
        if self.every < 1:
            raise ValueError(f"--every must be >= 1, got {self.every}")
        if self.holdout is not None and not 1 <= self.holdout < self.every:
            raise ValueError(
                f"--holdout must be at least 1 and below --every ({self.every}), so that new "
                f"labels are left to train the candidate; got {self.holdout}"
            )
        if not self.poll > 0:
            raise ValueError(f"--poll must be > 0 seconds, got {self.poll}")

    @property
    def log_path(self) -> Path:
        if self.distill is not None:
            return refit.log_path(self.distill)
        return Path(str(self.cache_dir)) / DistillationLog.RELATIVE_PATH
