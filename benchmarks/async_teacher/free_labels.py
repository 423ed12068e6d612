"""Free labels: states of the bootstrap recipe answered by the heuristic in-process (no LLM
call), and the surrogate fitted on them (bench-calls's baseline 1, what_if's warm start,
``benchmarks.async_throughput``'s model)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def has_labels(data: Path, labels: int) -> bool:
    """Whether ``data`` is a dataset of exactly ``labels`` rows."""
    import pandas as pd

    return data.is_file() and len(pd.read_parquet(data, columns=["action"])) == labels


def heuristic_labels(data: Path, labels: int, seed: int) -> Path:
    """``labels`` states of the bootstrap recipe (seeded by ``seed``) labeled by the heuristic
    in-process, a dataset at ``data``: free labels, no LLM call. Kept when ``data`` exists with
    as many rows (bench-calls's are what_if's warm start)."""
    import pandas as pd

    from benchmarks.async_teacher.score import heuristic_actions
    from benchmarks.async_teacher.states import bootstrap_rows
    from oracle_service.contract.schemas import ACTION_NAMES
    from surrogate.dataset import COLUMNS

    if has_labels(data, labels):
        return data
    rows = bootstrap_rows(labels, seed)
    actions = heuristic_actions([row["observation"] for row in rows])
    for row, action in zip(rows, actions, strict=True):
        row.update(action=action, label=ACTION_NAMES[action], source="heuristic",
                   backend="heuristic")  # fmt: skip
    data.parent.mkdir(parents=True, exist_ok=True)
    tmp = data.with_suffix(".tmp")
    pd.DataFrame(rows, columns=list(COLUMNS)).to_parquet(tmp, index=False)
    tmp.replace(data)
    return data


def heuristic_model(out: Path, labels: int, seed: int, model: str = "xgb") -> Path:
    """A surrogate (``surrogate.fit``, scene features) on :func:`heuristic_labels` (its dataset
    beside it, ``out`` with suffix ``.parquet``). Kept when ``out`` exists."""
    if out.exists():
        return out
    data = heuristic_labels(out.with_suffix(".parquet"), labels, seed)
    with out.with_suffix(".log").open("ab") as log:
        subprocess.run(
            [sys.executable, "-m", "surrogate.fit", "--data", str(data), "--features", "scene",
             "--preprocessing", "scene", "--model", model, "--tsne-rows", "0",
             "--seed", str(seed), "--out", str(out)],
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, check=True,
        )  # fmt: skip
    return out
