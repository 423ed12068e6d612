"""Feature matrices of a labeled dataset: ``raw`` (the thesis's 50) and ``scene``.

The definitions live in :mod:`oracle_service.features`, which the oracle's ``surrogate`` link
uses too, so a model sees the same numbers in training and in service.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from oracle_service.features import FEATURE_NAMES, FEATURE_SETS, LANE_COLUMN, Batch, features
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


def batch_of(observations: pd.Series | list[str]) -> Batch:
    """Stack wire-contract observations (JSON strings) into a :class:`Batch`."""
    bodies = [json.loads(o) for o in observations]
    return Batch.from_records(
        [b["kinematics"] for b in bodies],
        [int(b.get("lanes_count", 4)) for b in bodies],
        [b.get("last_action") for b in bodies],
    )


def matrix(frame: pd.DataFrame, feature_set: str) -> np.ndarray:
    """The [rows, features] matrix of ``feature_set`` for every row of ``frame``."""
    return features(batch_of(frame["observation"]), feature_set)
