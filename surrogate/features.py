"""Feature matrices of a labeled dataset: ``raw`` (the thesis's 50) and ``scene``.

The definitions live in :mod:`oracle_service.domain.features`, which the oracle's ``surrogate`` link
uses too, so a model sees the same numbers in training and in service.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import ValidationError

from oracle_service.contract.schemas import Observation
from oracle_service.domain.features import FEATURE_NAMES, FEATURE_SETS, LANE_COLUMN, Batch, features
from surrogate.errors import DatasetUnreadable

__all__ = ["FEATURE_NAMES", "FEATURE_SETS", "LANE_COLUMN", "batch_of", "load", "matrix"]

REQUIRED = ("episode", "observation", "action", "vehicles_density")


def load(path: Path | str) -> pd.DataFrame:
    """A dataset written by ``surrogate.dataset``, checked for the columns the fit needs."""
    path = Path(path)
    if not path.is_file():
        raise DatasetUnreadable(
            f"no dataset at {path} (make one with `python -m surrogate.dataset`)"
        )
    try:
        frame = pd.read_parquet(path)
    except (OSError, ValueError) as exc:  # pyarrow's errors derive from these
        raise DatasetUnreadable(f"{path} is not a Parquet dataset: {exc}") from exc
    missing = [c for c in REQUIRED if c not in frame.columns]
    if missing:
        raise DatasetUnreadable(
            f"{path} lacks the column(s) {missing}; was it made by surrogate.dataset?"
        )
    if frame.empty:
        raise DatasetUnreadable(f"{path} holds no rows")
    return frame


def batch_of(observations: Iterable[str | Observation]) -> Batch:
    """Stack wire-contract observations (JSON strings, or requests already read) into a
    :class:`Batch`, each read as the oracle reads a request body (strictly, its optional
    fields filled in as it fills them: ``Batch.of``, the oracle's own); raises
    :class:`DatasetUnreadable` naming the first one the wire contract refuses."""
    read: list[Observation] = []
    for i, o in enumerate(observations):
        if isinstance(o, Observation):
            read.append(o)
            continue
        try:
            read.append(Observation.model_validate_json(o, strict=True))
        except ValidationError as exc:
            raise DatasetUnreadable(
                f"observation {i} is not a request the oracle accepts: {exc}"
            ) from exc
    return Batch.of(read)


def matrix(frame: pd.DataFrame, feature_set: str) -> np.ndarray:
    """The [rows, features] matrix of ``feature_set`` for every row of ``frame``."""
    return features(batch_of(frame["observation"]), feature_set)
