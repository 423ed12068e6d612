"""Where a run's checkpoints are: ``dqn_<steps>_steps.zip`` and the newest replay buffer.

Kept apart from :mod:`trainer.callbacks` so that finding a checkpoint needs no SB3 import.
"""

from __future__ import annotations

import logging
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from common.files import write_atomically

log = logging.getLogger(__name__)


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
    buffer = buffer_path(out, steps)
    return model, buffer if buffer.exists() else None


def usable_checkpoint(out: Path) -> tuple[Path, Path | None] | None:
    """The newest checkpoint of ``out`` whose model file is a whole zip archive: one that a
    killed process left half-written (runs from before the writes were atomic) is renamed
    ``*.corrupt`` and the one before it is taken."""
    while (found := latest_checkpoint(out)) is not None:
        model = found[0]
        try:
            with zipfile.ZipFile(model) as archive:
                if archive.testzip() is None:
                    return found
        except (zipfile.BadZipFile, OSError):
            pass
        log.warning("checkpoint %s is not a whole zip archive; using the one before it", model)
        model.rename(model.with_suffix(".zip.corrupt"))
    return None


def model_path(out: Path, steps: int) -> Path:
    """Where the model of the checkpoint at ``steps`` is (SB3's ``dqn_<steps>_steps.zip``)."""
    return Path(out) / "checkpoints" / f"dqn_{steps}_steps.zip"


def buffer_path(out: Path, steps: int) -> Path:
    """Where the replay buffer of the checkpoint at ``steps`` is."""
    return Path(out) / "checkpoints" / f"dqn_replay_buffer_{steps}_steps.pkl"


def rewind_monitors(out: Path, steps: int, n_envs: int) -> None:
    """Before a resume from the checkpoint at ``steps``: drop the Monitor episodes logged
    after it (they are replayed), in every env's file."""
    for path in sorted((Path(out) / "monitor").glob("*.monitor.csv")):
        kept = trim_monitor(path, steps // n_envs)
        log.info("resuming at %d steps: kept %d episodes of %s", steps, kept, path.name)


def stats_path(out: Path, steps: int) -> Path:
    """Where the shaping's counts at checkpoint ``steps`` are saved (``Checkpoints``)."""
    return Path(out) / "checkpoints" / f"oracle_stats_{steps}_steps.json"


def rng_path(out: Path, steps: int) -> Path:
    """Where the random streams at checkpoint ``steps`` are saved (the envs', the agent's)."""
    return Path(out) / "checkpoints" / f"rng_{steps}_steps.pkl"


def checkpoint_steps(model: Path) -> int:
    """The step count in a ``dqn_<steps>_steps.zip`` name."""
    m = re.fullmatch(r"dqn_(\d+)_steps\.zip", Path(model).name)
    if m is None:
        raise ValueError(f"{model} is not a dqn_<steps>_steps.zip checkpoint")
    return int(m.group(1))


def trim_monitor(path: Path, env_steps: int) -> int:
    """Keep the episodes of SB3 Monitor file ``path`` that ended within its env's first
    ``env_steps`` steps (a resumed run replays the steps after its checkpoint, so the episodes
    logged after it would be counted twice); returns the episodes kept."""
    lines = Path(path).read_text(encoding="utf-8").splitlines(keepends=True)
    head = [line for line in lines[:2] if line.startswith("#") or line.startswith("r,")]
    kept, steps = list(head), 0
    for line in lines[len(head) :]:
        fields = line.strip().split(",")
        if len(fields) < 2:
            break
        try:
            steps += int(float(fields[1]))
        except ValueError:
            break
        if steps > env_steps:
            break
        kept.append(line)
    write_atomically(Path(path), "".join(kept))
    return len(kept) - len(head)


def random_streams(model: Any) -> dict[str, Any]:
    """The random streams a checkpoint saves: each env's (``ThesisKnobs.rng_state``), and the
    agent's (numpy's global generator: SB3's epsilon draws and batch sampling; torch's; the
    action space's: random actions). Loading a model re-seeds them all with the run's seed,
    which would replay the run's first episodes and draws."""
    import torch

    return {
        "envs": model.get_env().env_method("rng_state"),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
        "action_space": model.action_space.np_random.bit_generator.state,
    }


def continue_streams(model: Any, streams: dict[str, Any]) -> None:
    """After a resumed run's model is loaded: continue the streams of :func:`random_streams`,
    and cancel the reset seeds the load gave the envs (SB3 re-seeds them with the run's
    seed), so that the next episodes are new ones."""
    import torch

    venv = model.get_env()
    for index, state in enumerate(streams["envs"]):
        venv.env_method("set_rng_state", state, indices=[index])
    venv.unwrapped._reset_seeds()  # the next reset draws from the continued streams
    np.random.set_state(streams["numpy"])
    torch.set_rng_state(streams["torch"])
    model.action_space.np_random.bit_generator.state = streams["action_space"]
