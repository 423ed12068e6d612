"""Reference runs: committed model directories of another study, evaluated as arms of this
one and never trained by it.

    [references."rl (thesis)"]
    runs = ["results/models/thesis/highway-rl-s0", "results/models/thesis/highway-rl-s1"]
    note = "trained before the fixes of issue 26 part 3"   # optional, shown in the report
    [references."rl+llm (thesis)"]
    runs = ["results/models/thesis/highway-rl-llm-s0", "results/models/thesis/highway-rl-llm-s1"]
    compare = ["rl (thesis)"]      # optional: differences this - that besides every arm's

Each directory (relative to the repository root, or absolute) holds ``model.zip`` and
``config.json``; the run's training seed is its ``config.json``'s, its env that config's, and
``trainer.evaluate --runs`` evaluates it with the policy that config implies
(:func:`trainer.arms.policy_of`). In the training setting it drives this study's training
``EnvConfig`` (``--env-config``), so that it meets the same episodes as the study's runs.
Its episodes are tagged with the reference's label (``arm`` in ``episodes.csv``).
"""

from __future__ import annotations

import json
import re
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trainer.arms import REFERENCE, policy_of
from trainer.study.errors import StudyError

ROOT = Path(__file__).resolve().parents[2]  # the repository root: relative paths start here
_KEYS = {"runs", "note", "compare"}


@dataclass(frozen=True)
class ReferenceRun:
    """One committed run directory of a reference."""

    path: Path  # the directory: model.zip and config.json
    seed: int  # its training seed (config.json)
    env: str  # the env it was trained on (config.json's env)
    policy: str  # what trainer.evaluate groups it into (trainer.arms.policy_of)


@dataclass(frozen=True)
class Reference:
    """A study file's ``[references."<label>"]``."""

    label: str  # as tables show it, e.g. "rl (thesis)"
    runs: tuple[ReferenceRun, ...]
    note: str = ""  # said of it in the report
    compare: tuple[str, ...] = ()  # labels (references or arms) its differences are taken from

    @property
    def env(self) -> str:
        return self.runs[0].env

    @property
    def slug(self) -> str:
        """The label as a folder name: ``rl-llm-thesis`` of ``rl+llm (thesis)``."""
        return re.sub(r"[^a-z0-9]+", "-", self.label.lower()).strip("-")

    def name(self, run: ReferenceRun) -> str:
        """The evaluation folder of one of its runs: ``ref-<slug>-s<seed>`` (apart from the
        study's runs, which start with their env's name)."""
        return f"ref-{self.slug}-s{run.seed}"


def _run(where: str, text: Any, root: Path) -> ReferenceRun:
    if not isinstance(text, str) or not text:
        raise StudyError(f"{where} runs must be directory paths, got {text!r}")
    path = Path(text) if Path(text).is_absolute() else root / text
    for name in ("model.zip", "config.json"):
        if not (path / name).is_file():
            raise StudyError(
                f"{where}: {path} has no {name} (a reference run is a finished model directory: "
                "model.zip and config.json)"
            )
    try:
        config = json.loads((path / "config.json").read_text(encoding="utf-8"))
        policy = policy_of(config)
        seed, env = config["seed"], config["env"]["env"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise StudyError(f"{where}: {path / 'config.json'} is not a run's config: {exc}") from exc
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise StudyError(f"{where}: {path / 'config.json'} seed is {seed!r}, not an integer")
    return ReferenceRun(path=path, seed=seed, env=str(env), policy=policy)


def parse(
    tables: Any,
    *,
    envs: Collection[str],
    labels: Collection[str],
    root: Path = ROOT,
) -> tuple[Reference, ...]:
    """The references of a study file's ``[references]`` tables; ``envs`` the study's,
    ``labels`` its arms' (a reference needs another label); raises StudyError."""
    if tables is None:
        return ()
    if not isinstance(tables, Mapping):
        raise StudyError(f'[references] must be tables [references."<label>"], got {tables!r}')
    found: list[Reference] = []
    for label, table in tables.items():
        where = f'[references."{label}"]'
        if not label.strip() or "/" in label or label in labels or label == REFERENCE:
            raise StudyError(
                f"{where}: a reference's label is its own (not {REFERENCE!r}, an arm of the "
                "study, nor with a '/')"
            )
        if not isinstance(table, Mapping):
            raise StudyError(f"{where} must be a table")
        unknown = sorted(set(table) - _KEYS)
        if unknown:
            raise StudyError(f"{where}: unknown key(s) {unknown}; known: {sorted(_KEYS)}")
        paths = table.get("runs")
        if not isinstance(paths, list) or not paths:
            raise StudyError(f"{where} needs runs, a non-empty list of model directories")
        runs = tuple(_run(where, p, root) for p in paths)
        seeds = [r.seed for r in runs]
        if len(set(seeds)) != len(seeds):
            raise StudyError(f"{where}: its runs' training seeds {seeds} repeat")
        if len({r.env for r in runs}) != 1 or runs[0].env not in envs:
            raise StudyError(
                f"{where}: its runs are trained on {sorted({r.env for r in runs})}; they must "
                f"share one env of the study ({sorted(envs)})"
            )
        if len({r.policy for r in runs}) != 1:
            raise StudyError(
                f"{where}: its runs are of several policies {[r.policy for r in runs]}"
            )
        note, compare = table.get("note", ""), table.get("compare", [])
        if not isinstance(note, str):
            raise StudyError(f"{where} note must be a string, got {note!r}")
        if not isinstance(compare, list) or not all(isinstance(c, str) for c in compare):
            raise StudyError(f"{where} compare must be a list of labels, got {compare!r}")
        found.append(Reference(str(label), runs, note, tuple(compare)))
    known = {*labels, *(r.label for r in found)}
    for ref in found:
        bad = [c for c in ref.compare if c not in known or c == ref.label]
        if bad:
            raise StudyError(
                f'[references."{ref.label}"] compare {bad}: not another arm or reference of the '
                f"study ({sorted(known)})"
            )
    slugs = [r.slug for r in found]
    if len(set(slugs)) != len(slugs):
        raise StudyError(f"two references have the same folder name: {slugs}")
    return tuple(found)
