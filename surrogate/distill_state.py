"""The distiller's directory (``--out-dir``): its state, its decisions, the model files.

::

    state.json          what it has done: the log bytes its rounds used, the model it serves
    decisions.jsonl     one line per round: the counts, both scores, the decision and why
    fits.log            what surrogate.fit printed during each round's fit
    models/model-0001.skops, model-0001.data.parquet, model-0002.skops, ...

``state.json`` is replaced atomically (a temporary file, fsync, rename), so a crash leaves the
old state or the new one; a decision line is written (and fsynced) before the state that it
explains. Model numbers only grow (past every file in ``models/`` and every number the state
has given out), so a served file is never overwritten; a candidate that was not swapped in is
removed with its rows. The training rows of a served model are kept while it is served: the
ones of older models are the log up to the offset in their decision plus the dataset.
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from common.files import write_atomically
from surrogate.errors import DistillerStateMismatch
from surrogate.refit import data_path_of

STATE = "state.json"
DECISIONS = "decisions.jsonl"
FITS_LOG = "fits.log"
MODELS = "models"
_MODEL_NAME = re.compile(r"model-(\d+)\.")


@dataclass
class ServedModel:
    """A model the distiller swapped in."""

    path: str  # absolute, as the oracle was told
    version: int
    trained_end: int  # [bytes] the log offset its training rows stop at
    accuracy: float  # its score on the holdout of the round that swapped it in
    round: int


@dataclass
class State:
    """What the distiller has done, as ``state.json`` keeps it."""

    log: str | None = None  # the log it follows (for the reader; its head identifies it)
    log_head: str | None = None  # sha256 of the log's first line
    fitted_end: int = 0  # [bytes] the labels before this offset were used by a round
    labels_fitted: int = 0  # teacher labels up to fitted_end
    bad_lines: int = 0  # lines up to fitted_end that are no valid record (skipped, not fitted)
    rounds: int = 0
    last_version: int = 0  # the highest model number given out
    serving: ServedModel | None = None
    updated: float = field(default_factory=time.time)  # [s, Unix time]

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> State:
        serving = data.get("serving")
        return cls(
            **{k: v for k, v in data.items() if k != "serving"},
            serving=ServedModel(**serving) if serving is not None else None,
        )


class Workdir:
    """The files of one distiller under ``root``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.models = self.root / MODELS
        self.state_path = self.root / STATE
        self.decisions_path = self.root / DECISIONS
        self.fits_log = self.root / FITS_LOG

    def load_state(self) -> State:
        """The saved state, or a fresh one when there is none."""
        if not self.state_path.exists():
            return State()
        try:
            return State.from_json(json.loads(self.state_path.read_text()))
        except (OSError, ValueError, TypeError) as exc:
            raise DistillerStateMismatch(
                f"the distiller's state {self.state_path} is unreadable ({exc}); move it away "
                "to start over (the labels it used will be fitted again)"
            ) from exc

    def save_state(self, state: State) -> None:
        state.updated = time.time()
        write_atomically(self.state_path, json.dumps(asdict(state), indent=1) + "\n")

    def record(self, decision: dict[str, Any]) -> None:
        """Append one decision line and make it durable."""
        self.root.mkdir(parents=True, exist_ok=True)
        line = json.dumps(decision, separators=(",", ":"), allow_nan=False) + "\n"
        with self.decisions_path.open("a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())

    def decisions(self) -> list[dict[str, Any]]:
        """Every complete decision line written so far."""
        if not self.decisions_path.exists():
            return []
        lines = self.decisions_path.read_text().splitlines(keepends=True)
        return [json.loads(line) for line in lines if line.endswith("\n")]

    def next_model(self, state: State) -> tuple[int, Path]:
        """A model number and file name never used before in this directory."""
        self.models.mkdir(parents=True, exist_ok=True)
        used = [int(m.group(1)) for p in self.models.iterdir() if (m := _MODEL_NAME.match(p.name))]
        version = max([state.last_version, *used]) + 1
        state.last_version = version
        return version, self.models / f"model-{version:04d}.skops"

    def discard(self, model: Path, *, keep_model: bool = False) -> None:
        """Remove a model's training rows and, unless ``keep_model``, the model file."""
        paths = [data_path_of(model)] + ([] if keep_model else [model])
        for path in paths:
            path.unlink(missing_ok=True)
            path.with_name(path.name + ".tmp").unlink(missing_ok=True)
