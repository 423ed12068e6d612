"""The sets of states the teachers answer on, each fixed once and kept beside the record.

* ``fixture``: the scene test set, ``tests/fakes/teacher/training_states.json`` (400 states of
  ``bootstrap_rows(400, seed=0)``, what the prompt teacher's tests decide on);
* ``training``: the LLM benchmark's own training states,
  ``benchmarks.async_teacher.states.bootstrap_rows(n, seed)`` (mixed heuristic/random driving
  in the training traffic: states from real episodes), simulated once into
  ``<workdir>/states/training-<n>-s<seed>.json`` (``benchmarks.prompt_teacher.states``' format,
  the same rounding), so that every part of a run in several sittings answers the same states.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from benchmarks.prompt_teacher.states import DEFAULT_OUT, read, write

SETS = ("fixture", "training")


def state_set(name: str, n: int, seed: int, workdir: Path) -> tuple[str, list[dict[str, Any]]]:
    """``(where the states come from, the states)`` of set ``name``."""
    if name == "fixture":
        return f"fixture {DEFAULT_OUT.name} (bootstrap_rows(400, seed=0))", read(DEFAULT_OUT)
    if name != "training":
        raise ValueError(f"unknown state set {name!r}; expected one of {', '.join(SETS)}")
    if n < 1:
        raise ValueError(f"a state set needs at least 1 state, got {n}")
    path = workdir / "states" / f"training-{n}-s{seed}.json"
    if not path.exists():
        print(f"simulating {n} training states (seed {seed}) into {path} ...", file=sys.stderr)
        tmp = path.with_suffix(".tmp")
        write(n, seed, tmp)
        tmp.replace(path)
    return f"benchmarks.async_teacher.states.bootstrap_rows({n}, seed={seed})", read(path)
