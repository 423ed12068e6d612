"""Where a run's checkpoints are: ``dqn_<steps>_steps.zip`` and the newest replay buffer.

Kept apart from :mod:`trainer.callbacks` so that finding a checkpoint needs no SB3 import.
"""

from __future__ import annotations

import re
from pathlib import Path


def latest_checkpoint(out: Path) -> tuple[Path, Path | None] | None:
    """The newest ``OUT/checkpoints/dqn_<steps>_steps.zip`` of run directory ``out`` and its
    replay buffer (None when it is gone); None when there is no checkpoint."""
    folder = Path(out) / "checkpoints"
    found = []
    for path in folder.glob("dqn_*_steps.zip"):
        m = re.fullmatch(r"dqn_(\d+)_steps\.zip", path.name)
        if m:
            found.append((int(m.group(1)), path))
    if not found:
        return None
    steps, model = max(found)
    buffer = folder / f"dqn_replay_buffer_{steps}_steps.pkl"
    return model, buffer if buffer.exists() else None
