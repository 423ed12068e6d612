"""``python -m surrogate.refit``: retrain on the dataset plus the LLM's answers, hot-swap it in.

The oracle appends every LLM answer to its distillation log (``<cache dir>/distill/
llm-answers.jsonl``, see :mod:`oracle_service.distill`). Refitting:

1. reads the labeled dataset (``--data``, optional) and the log (``--distill``), keeping the
   highway answers of ``--teacher`` (default: every model in the log); the log is read as the
   oracle writes it (:class:`oracle_service.distill.LogRecord`), its bad lines skipped and
   their number printed;
2. merges them, the log's answer winning where the same observation is in both (it is the
   teacher's own word); each log record is its own group in the held-out split;
3. writes the merged rows beside the model (``<out>.data.parquet``: the data hash in the model
   file refers to it) and fits with ``surrogate.fit`` (report included with ``--report``);
4. with ``--oracle-url``, swaps the new model into the running oracle (``PUT /backend`` with
   ``surrogate_path``; needs ``--admin-key``), keeping its chain, and the threshold unless
   ``--min-confidence`` says otherwise (``auto``: the one the new model's coverage table
   recommends). The oracle loads the file from its own disk, so the path must be valid there.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from pydantic import ValidationError

from common.cli import add_arguments, from_args, option
from common.files import replacing
from oracle_service import surrogate_model
from oracle_service.contract.schemas import Observation
from oracle_service.distill import DistillationLog, LogRecord, Skipped
from surrogate import features as sf
from surrogate import fit
from surrogate.errors import DatasetUnreadable, SurrogateError
from surrogate.fit import FeatureSet, require, shown
from trainer.client import OracleClient
from trainer.errors import OracleRequestFailed


def distilled_rows(
    path: Path, teacher: str | None = None, skipped: Skipped | None = None
) -> pd.DataFrame:
    """The highway answers of the distillation log as dataset rows; its bad lines are skipped
    (and counted in ``skipped``, when given)."""
    return label_rows(
        r for _, r in DistillationLog.reading(path).records(0, skipped) if is_label(r, teacher)
    )


def is_label(record: LogRecord, teacher: str | None = None) -> bool:
    """Whether a log record is a highway answer (of ``teacher``, when given)."""
    return record.observation.env == "highway" and (teacher is None or record.model == teacher)


def label_rows(records: Iterable[LogRecord]) -> pd.DataFrame:
    """Log records (those :func:`is_label` keeps) as dataset rows, each its own group; the
    observation as the oracle read it (its JSON, ``null`` for an optional field not sent)."""
    rows: list[dict[str, Any]] = []
    for record in records:
        rows.append(
            {
                "episode": -1 - len(rows),  # every answer its own group
                "step": 0,
                "vehicles_density": float("nan"),
                "observation": record.observation.model_dump_json(),
                "action": record.action,
                "label": record.label,
                "source": record.model,
                "backend": "distill",
            }
        )
    return pd.DataFrame(rows)


def merge(
    dataset: pd.DataFrame | None, distilled: pd.DataFrame, keys: list[str] | None = None
) -> pd.DataFrame:
    """Dataset rows and log rows; a log answer replaces the dataset's label of the same
    observation (``keys``: the dataset rows' :func:`canonical` spellings, if known)."""
    if dataset is None or dataset.empty:
        return distilled.reset_index(drop=True)
    if distilled.empty:
        return dataset.reset_index(drop=True)
    key = keys if keys is not None else [canonical(o) for o in dataset["observation"]]
    answered = {canonical(o) for o in distilled["observation"]}
    kept = dataset[[k not in answered for k in key]]
    return pd.concat([kept, distilled], ignore_index=True)


def canonical(observation: str | dict[str, Any] | Observation) -> str:
    """One spelling of an observation (JSON text, the decoded body, or the request read), to
    compare them by: the request as the oracle reads it, its defaults filled in. A dataset row
    that leaves out ``prompt`` and the log's record of the same request (which the oracle
    writes with ``"prompt": "full"``) are one observation. A body the contract refuses is
    compared as written."""
    if not isinstance(observation, Observation):
        body = json.loads(observation) if isinstance(observation, str) else observation
        try:
            observation = Observation.model_validate(body)
        except ValidationError:
            return json.dumps(body, sort_keys=True, separators=(",", ":"))
    return json.dumps(observation.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))


@dataclass(frozen=True, kw_only=True)
class RefitOptions:
    """The options of ``python -m surrogate.refit``."""

    data: Path | None = field(
        default=None, metadata=option("labeled dataset (Parquet)", **shown("the log alone"))
    )
    distill: Path = field(
        metadata=option(
            "the oracle's distillation log: <cache dir>/distill/llm-answers.jsonl, or the cache "
            "dir itself; required",
            **shown("none"),
        )
    )
    teacher: str | None = field(
        default=None,
        metadata=option("keep only this model's answers", **shown("every model in the log")),
    )
    out: Path = field(metadata=option("the new model file; required", **shown("none")))
    model: str = "xgb"  # as surrogate.fit --model
    features: FeatureSet = "scene"  # the feature set to fit on and serve
    preprocessing: str | None = field(
        default=None,
        metadata=option(
            "as surrogate.fit --preprocessing", **shown("the preset that suits --features")
        ),
    )
    report: Path | None = field(
        default=None, metadata=option("directory for the report", **shown("no report"))
    )
    oracle_url: str | None = field(
        default=None, metadata=option("swap the model into this oracle", **shown("no swap"))
    )
    admin_key: str | None = field(
        default=None,
        metadata=option("the oracle's admin key, for the swap", env="ORACLE_ADMIN_KEY"),
    )
    api_key: str | None = field(
        default=None, metadata=option("the oracle's API key", env="ORACLE_API_KEY")
    )
    min_confidence: str | None = field(
        default=None,
        metadata=option(
            "threshold to set with the swap: a number, or 'auto' for the new model's "
            "recommendation",
            **shown("keep the oracle's"),
        ),
    )
    seed: int = 0  # as surrogate.fit --seed


def build_parser() -> argparse.ArgumentParser:
    """The command line: the fields of :class:`RefitOptions`."""
    p = argparse.ArgumentParser(
        prog="python -m surrogate.refit",
        description="Retrain the surrogate on the dataset plus the oracle's distillation log "
        "of LLM answers, then hot-swap it into a running oracle.",
    )
    add_arguments(p, RefitOptions)
    return p


def parse_args(argv: list[str] | None = None) -> RefitOptions:
    parser = build_parser()
    namespace = parser.parse_args(argv)
    require(parser, namespace, "--distill", "--out")
    return from_args(RefitOptions, namespace)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        data_path = write_rows(args.data, args.distill, args.teacher, args.out)
    except SurrogateError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    code = fit_model(
        data_path, args.out, model=args.model, features=args.features,
        preprocessing=args.preprocessing, seed=args.seed, report=args.report,
    )  # fmt: skip
    if code != 0 or args.oracle_url is None:
        return code
    threshold = new_threshold(args.out, args.min_confidence)
    try:
        with OracleClient(
            args.oracle_url, api_key=args.api_key, admin_key=args.admin_key
        ) as client:
            state = swap_in(client, args.out, threshold)
    except OracleRequestFailed as exc:
        print(f"error: the oracle did not take the new model: {exc}", file=sys.stderr)
        return 1
    print(
        f"swapped into {args.oracle_url}: {state['links']['surrogate']['detail']}; chain "
        f"{','.join(state['chain'])}, surrogate_min_confidence {state['surrogate_min_confidence']}"
    )
    return 0


def fit_model(
    data_path: Path,
    out: Path,
    *,
    model: str,
    features: FeatureSet,
    preprocessing: str | None = None,
    seed: int = 0,
    report: Path | None = None,
    refit: bool = True,
) -> int:
    """``surrogate.fit`` of one ``model`` on the rows at ``data_path``, saving it to ``out``
    (atomically; fitted again on every row unless ``refit`` is false); its exit status."""
    fit_args = [
        "--data", str(data_path), "--features", features, "--model", model,
        "--no-density-split", "--tsne-rows", "0",
        "--out", str(out), "--serve-features", features, "--seed", str(seed),
    ]  # fmt: skip
    if preprocessing is not None:
        fit_args += ["--preprocessing", preprocessing]
    if report is not None:
        fit_args += ["--report", str(report)]
    if not refit:
        fit_args.append("--no-refit")
    return fit.main(fit_args)


def write_rows(data: Path | None, distill: Path, teacher: str | None, out: Path) -> Path:
    """Merge the dataset and the log's answers and write them beside ``out``
    (``<out>.data.parquet``); raises :class:`DatasetUnreadable` when there is nothing to fit."""
    distill_path = log_path(distill)
    if not distill_path.is_file():
        raise DatasetUnreadable(f"no distillation log at {distill_path}")
    dataset = sf.load(data) if data is not None else None
    skipped = Skipped()
    distilled = distilled_rows(distill_path, teacher, skipped)
    bad = f"; {skipped}" if skipped.count else ""
    merged = merge(dataset, distilled)
    if merged.empty:
        raise DatasetUnreadable(
            f"nothing to fit: the dataset and the log hold no highway rows{bad}"
        )
    from_data = f" + {len(merged) - len(distilled)} dataset rows from {data}" if data else ""
    print(
        f"refit on {len(merged)} rows: {len(distilled)} LLM answers from {distill_path}"
        f"{from_data}{bad}"
    )
    return write_merged(merged, out)


def log_path(distill: Path) -> Path:
    """The log file itself, given it or the oracle's cache directory."""
    return distill / DistillationLog.RELATIVE_PATH if distill.is_dir() else distill


def data_path_of(out: Path) -> Path:
    """Where the training rows of the model file ``out`` are written: ``<out>.data.parquet``."""
    return out.with_name(out.stem + ".data.parquet")


def write_merged(merged: pd.DataFrame, out: Path) -> Path:
    """Write the training rows of the model ``out`` beside it (atomically); their path."""
    path = data_path_of(out)
    with replacing(path) as tmp:
        merged.to_parquet(tmp, index=False)
    return path


def swap_in(
    client: OracleClient,
    model: Path,
    threshold: float | None = None,
    chain: list[str] | None = None,
) -> dict[str, Any]:
    """Swap the model file ``model`` into the oracle (``PUT /backend`` with its absolute
    path), keeping the oracle's chain unless ``chain`` is given and its threshold unless
    ``threshold`` is. The new ``GET /backend`` state; raises :class:`OracleRequestFailed`
    when the oracle is unreachable or refuses the file."""
    current = client.backend()
    return client.set_backend(
        chain if chain is not None else current["chain"],
        surrogate_min_confidence=(
            threshold if threshold is not None else current["surrogate_min_confidence"]
        ),
        surrogate_path=str(model.resolve()),
    )


def new_threshold(model: Path, min_confidence: str | None) -> float | None:
    """The threshold ``--min-confidence`` asks for with the model ``model``: ``None`` keeps
    the oracle's (also when ``auto`` finds no recommendation in the model, said on stdout)."""
    if min_confidence == "auto":
        threshold = surrogate_model.load(model).meta.get("recommended_min_confidence")
        if threshold is None:
            print("the new model recommends no threshold (coverage target not reached); "
                  "keeping the oracle's")  # fmt: skip
        return threshold
    return None if min_confidence is None else float(min_confidence)


if __name__ == "__main__":
    raise SystemExit(main())
