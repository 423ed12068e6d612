"""What the trainer was served at every step, recorded beside training and kept across a resume.

Every ask of the trainer's oracle client is one row: the step (counted over the whole run, a
resume continuing from its checkpoint), the wall time since the run began, the request body,
and the answer as served (action, source, ``deferred``; action ``-1`` when the ask failed, a
step trained on the env reward alone). Rows are flushed to ``<dir>/steps-<first>.parquet``
every ``flush_every`` steps (the trainer's checkpoint interval), so after a crash the rows up to
the last checkpoint are on disk and :func:`resume` trims whatever came after it.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

from trainer.client import OracleClient

COLUMNS = ("step", "t", "observation", "action", "source", "deferred")


class StepLog:
    """Rows of served answers, flushed to parquet chunks of ``flush_every`` steps."""

    def __init__(self, folder: Path, first_step: int = 0, flush_every: int = 10_000) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.step = first_step
        self.flush_every = flush_every
        self.started = time.monotonic() - elapsed(self.folder)
        self._rows: list[tuple[Any, ...]] = []
        self._lock = threading.Lock()

    def add(self, body: dict[str, Any], rec: dict[str, Any] | None) -> None:
        row = (
            self.step,
            time.monotonic() - self.started,
            json.dumps(body, separators=(",", ":")),
            int(rec["action"]) if rec is not None else -1,
            str(rec.get("source", "")) if rec is not None else "miss",
            bool(rec.get("deferred", False)) if rec is not None else False,
        )
        with self._lock:
            self._rows.append(row)
            self.step += 1
            if len(self._rows) >= self.flush_every:
                self._flush()

    def close(self) -> None:
        with self._lock:
            self._flush()

    def _flush(self) -> None:
        if not self._rows:
            return
        import pandas as pd

        frame = pd.DataFrame(self._rows, columns=list(COLUMNS))
        path = self.folder / f"steps-{int(frame['step'].iloc[0]):07d}.parquet"
        tmp = path.with_suffix(".tmp")
        frame.to_parquet(tmp, index=False)
        tmp.replace(path)
        self._rows = []


#: [s] a gap this long between two recorded steps is a pause of the whole run (its processes
#: stopped with SIGSTOP, ``scripts/pause_long_runs.sh``), not work: no DQN step, checkpoint or
#: model swap of this benchmark takes a minute. (A resume whose start-up, before its first step,
#: takes over a minute is counted as a pause as well.)
PAUSE_S = 60.0


def without_pauses(times: Any) -> Any:
    """``times`` with every pause (a gap over :data:`PAUSE_S`) cut out: the clock of the run as
    if it had never been stopped, which the replay follows (a stopped run asked nothing)."""
    import numpy as np

    t = np.asarray(times, dtype=float)
    if len(t) == 0:
        return t
    gaps = np.diff(t, prepend=t[0])
    gaps[gaps > PAUSE_S] = 0.0
    return t[0] + np.cumsum(gaps)


def paused(times: Any) -> float:
    """[s] spent in pauses (what :func:`without_pauses` cuts) between the recorded ``times``."""
    import numpy as np

    t = np.asarray(times, dtype=float)  # a list, an array or a column of the step log
    kept = without_pauses(t)
    return float(t[-1] - kept[-1]) if len(kept) else 0.0


def elapsed(folder: Path) -> float:
    """[s] of recorded time on disk: the training's clock at its last saved step, across every
    resume (a resumed run's clock continues from it)."""
    frame = read(folder)
    return float(frame["t"].max()) if len(frame) else 0.0


def read(folder: Path) -> Any:
    """Every recorded row, in step order."""
    import pandas as pd

    chunks = sorted(Path(folder).glob("steps-*.parquet"))
    if not chunks:
        return pd.DataFrame(columns=list(COLUMNS))
    frame = pd.concat([pd.read_parquet(c) for c in chunks], ignore_index=True)
    return frame.sort_values("step", kind="stable").reset_index(drop=True)


def resume(folder: Path, checkpoint_step: int) -> None:
    """Drop the rows of steps at or after ``checkpoint_step`` (training resumes there)."""
    import pandas as pd

    for chunk in sorted(Path(folder).glob("steps-*.parquet")):
        frame = pd.read_parquet(chunk)
        kept = frame[frame["step"] < checkpoint_step]
        if len(kept) == len(frame):
            continue
        if kept.empty:
            chunk.unlink()
        else:
            tmp = chunk.with_suffix(".tmp")
            kept.to_parquet(tmp, index=False)
            tmp.replace(chunk)


class RecordingClient(OracleClient):
    """The trainer's oracle client, recording every answer it was served into a
    :class:`StepLog` (whose ``step`` the budget pacer follows)."""

    def __init__(self, *args: Any, log: StepLog, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.log = log

    def recommend(self, observation: dict[str, Any]) -> dict[str, Any]:
        try:
            rec = super().recommend(observation)
        except Exception:
            self.log.add(observation, None)
            raise
        self.log.add(observation, rec)
        return rec

    def recommend_batch(self, observations: list[dict[str, Any]]) -> list[dict[str, Any]]:
        try:
            recs = super().recommend_batch(observations)
        except Exception:
            for body in observations:
                self.log.add(body, None)
            raise
        for body, rec in zip(observations, recs, strict=True):
            self.log.add(body, rec)
        return recs
