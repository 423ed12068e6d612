"""Where a study keeps its parts, and when a training run of it is finished."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from trainer.launch import is_done
from trainer.study.asynchronous import TEACHER_CALLS
from trainer.study.grid import RunSpec


class Placed(Protocol):
    """What has a folder under ``eval/``: an evaluation (:class:`trainer.study.evaluations.
    Evaluation`), by its setting's folder and its name."""

    @property
    def folder(self) -> str: ...

    @property
    def name(self) -> str: ...


@dataclass
class Layout:
    """Where a study keeps its parts (``out`` is the study directory)."""

    out: Path

    def run_dir(self, run: RunSpec) -> Path:
        return self.out / "runs" / run.name

    def eval_dir(self, setting: str, name: str) -> Path:
        return self.out / "eval" / setting / name

    def evaluation_dir(self, ev: Placed) -> Path:
        """``eval/<setting>/<name>``; with the shield ``eval/<setting>-shield/<name>``; on the
        validation episodes of a ``[choice]`` ``eval/val-<setting>/<name>``."""
        return self.eval_dir(ev.folder, ev.name)

    @property
    def oracles(self) -> Path:
        return self.out / "oracles"

    def async_dir(self, run: RunSpec) -> Path:
        """An ``rl+async`` run's own oracle cache, bootstrap and distiller."""
        return self.oracles / run.name

    @property
    def choice(self) -> Path:
        """The choice of a study with a ``[choice]`` (trainer.study.choice), once made."""
        return self.out / "choice.json"


def run_done(run: RunSpec, run_dir: Path) -> bool:
    """A finished run: trained, and for an asynchronous arm's its ledger written
    (``teacher_calls.json``, the driver's last step)."""
    ledger = not run.definition.asynchronous or (run_dir / TEACHER_CALLS).is_file()
    return is_done(run_dir) and ledger
