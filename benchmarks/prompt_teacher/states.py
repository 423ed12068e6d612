"""Write the fixed set of training states the prompt teacher's tests decide on.

The states are the LLM benchmark's own bootstrap states
(``benchmarks.async_teacher.states.bootstrap_rows``, the recipe of the retired
``benchmarks.llm_calls``, which made the checked-in file: mixed heuristic/random driving in the
training traffic, highway-fast-v0, 4 lanes), so that the tests of the teacher measure it where
the benchmark uses it. Simulating them takes about a minute per 300 states, too long for a
test; they are checked in instead::

    .venv/bin/python -m benchmarks.prompt_teacher.states --states 400 --seed 0 \\
        --out tests/fakes/teacher/training_states.json

Each observation is a ``/recommend`` body with the padding rows dropped and its numbers rounded
to 4 decimals (to keep the file small; the tests decide on the rounded observations, so the
rounding changes nothing they compare). One observation per line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from benchmarks.async_teacher.states import bootstrap_rows
from oracle_service.contract.schemas import Observation

DEFAULT_OUT = Path(__file__).resolve().parents[2] / "tests/fakes/teacher/training_states.json"


def compact(body: dict[str, Any], digits: int = 4) -> dict[str, Any]:
    """``body`` without its padding rows, numbers rounded to ``digits`` decimals."""
    rows = [i for i, row in enumerate(body["kinematics"]) if row[0] == 1.0]
    out = dict(body)
    out["kinematics"] = [[round(x, digits) for x in body["kinematics"][i]] for i in rows]
    if body.get("vehicle_lanes") is not None:
        out["vehicle_lanes"] = [body["vehicle_lanes"][i] for i in rows]
    Observation.model_validate(out)  # still a valid request
    return out


def write(states: int, seed: int, out: Path) -> int:
    bodies = [compact(json.loads(r["observation"])) for r in bootstrap_rows(states, seed)]
    header = {"source": f"benchmarks.async_teacher.states.bootstrap_rows({states}, seed={seed})"}
    lines = [json.dumps(header)] + [json.dumps(b, separators=(",", ":")) for b in bodies]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    return len(bodies)


def read(path: Path = DEFAULT_OUT) -> list[dict[str, Any]]:
    """The observations of a file :func:`write` wrote (its first line is the header)."""
    lines = path.read_text().splitlines()
    return [json.loads(line) for line in lines[1:] if line.strip()]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=400)
    parser.add_argument("--seed", type=int, default=0, help="the benchmark's own: 0")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    if args.states < 1:
        parser.error(f"--states must be at least 1, got {args.states}")
    n = write(args.states, args.seed, args.out)
    print(f"{n} states -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
