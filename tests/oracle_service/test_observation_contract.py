"""The observation's validation, pinned: what thousands of generated bodies (valid ones, and
ones that break each rule, many right at a lane's edge) are told, against what the validators
told them before their fast paths (recorded in tests/data/observation_contract.json from the
code of 728f7a4).

The bodies are made from a seeded generator; each recorded case carries a digest of its body,
so that a change to the generator shows as such rather than as a changed contract. To record
again (only when the contract is meant to change, saying so in the commit)::

    PYTHONPATH=<checkout> .venv/bin/python tests/oracle_service/test_observation_contract.py
"""

from __future__ import annotations

import hashlib
import json
import random
import sys
from pathlib import Path
from typing import Any

RECORD = Path(__file__).resolve().parent.parent / "data" / "observation_contract.json"
CASES = 4000
SEED = 27

# Offsets from a lane's centre line [m]: the tolerated band ends at +-2.5.
_EDGES = (0.0, 2.5, -2.5, 2.4999999999, -2.4999999999, 2.5000000001, -2.5000000001, 1.3, -2.0)


def _number(rng: random.Random, good: float, clean: bool) -> Any:
    """``good``, or (unless ``clean``) now and then something the contract refuses or converts."""
    if clean or rng.random() < 0.985:
        return good
    return rng.choice([1.5e5, -1.5e5, 1.0e5, "1.0", True, None, 3])


def _body(rng: random.Random) -> dict[str, Any]:
    clean = rng.random() < 0.6  # only the lanes and the lane edges may be wrong
    env = "highway" if rng.random() < 0.85 else "roundabout"
    lanes = rng.choice([None, None, 1, 2, 3, 4, 4, 5, 10] + ([] if clean else [0, 11]))
    road = lanes if isinstance(lanes, int) and 1 <= lanes <= 10 else 4 if env == "highway" else 2
    n_rows = rng.choice([1, 2, 5, 15, 15, 15, 0, 16]) if rng.random() < 0.1 else rng.randint(1, 15)
    if clean:
        n_rows = min(max(n_rows, 1), 15)
    off = 0.0 if clean and rng.random() < 0.8 else 1.0  # off the road now and then
    true_lanes = [rng.randrange(-int(off), road + int(off)) for _ in range(n_rows)]
    ego_y = (true_lanes[0] if true_lanes else 0) * 4.0 + rng.choice(_EDGES)
    rows: list[list[Any]] = []
    for i, lane in enumerate(true_lanes):
        presence: Any = 1.0 if i == 0 or rng.random() < 0.8 else 0.0
        if not clean and rng.random() < 0.02:
            presence = rng.choice([0.5, 2.0, -1.0, 0, 1, 0.0])
        y = lane * 4.0 + rng.choice(_EDGES)
        if rng.random() < 0.1 * off:
            y = rng.uniform(-20.0, 40.0)
        rel_y = y if i == 0 else y - ego_y
        row = [
            presence,
            _number(rng, rng.uniform(0, 300) if i == 0 else rng.uniform(-100, 100), clean),
            _number(rng, rel_y, clean),
            _number(rng, rng.uniform(-30, 30), clean),
            _number(rng, rng.uniform(-2, 2), clean),
        ]
        if not clean and rng.random() < 0.01:
            row = row[: rng.randint(0, 4)] if rng.random() < 0.5 else [*row, 0.0]
        rows.append(row)
    body: dict[str, Any] = {"env": env, "kinematics": rows}
    if not clean and rng.random() < 0.01:
        body["env"] = rng.choice(["city", 1])
    if lanes is not None:
        body["lanes_count"] = lanes
    wrong = 0.02 if clean else 0.1
    stated = [lane if rng.random() > wrong else rng.randrange(-2, road + 2) for lane in true_lanes]
    for i, row in enumerate(rows):
        if row and row[0] in (0, 0.0) and rng.random() < 0.5:
            stated[i] = -1
    if rng.random() < (0.9 if env == "roundabout" else 0.5) and stated:
        body["ego_lane"] = stated[0] if rng.random() < 0.95 else rng.randrange(-1, 11)
    if rng.random() < (0.9 if env == "roundabout" else 0.6):
        if not clean and rng.random() < 0.03:
            stated = stated[:-1] if rng.random() < 0.5 else [*stated, 0]
        body["vehicle_lanes"] = stated
    if rng.random() < 0.3:
        body["last_action"] = rng.choice(
            ["IDLE", "FASTER", "LANE_LEFT"] + ([] if clean else ["idle", 1])
        )
    if rng.random() < 0.1:
        body["prompt"] = rng.choice(
            ["full", "minimal", "no_verification"] + ([] if clean else ["short"])
        )
    if not clean and rng.random() < 0.005:
        body["extra"] = 1
    return body


def cases() -> list[str]:
    rng = random.Random(SEED)
    return [json.dumps(_body(rng)) for _ in range(CASES)]


def outcome(text: str) -> list[list[Any]]:
    """What strict validation (as the routes read a body) tells ``text``: ``[]`` when valid,
    else every error's type, location and message."""
    from pydantic import ValidationError

    from oracle_service.contract.schemas import Observation

    try:
        Observation.model_validate_json(text, strict=True)
    except ValidationError as exc:
        return [[e["type"], list(e["loc"]), e["msg"]] for e in exc.errors(include_url=False)]
    return []


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def test_every_generated_body_is_told_what_it_was_told_before() -> None:
    recorded = json.loads(RECORD.read_text())
    bodies = cases()
    assert len(recorded) == len(bodies)
    for i, (text, (digest, expected)) in enumerate(zip(bodies, recorded, strict=True)):
        assert _digest(text) == digest, f"case {i}: the generator changed, not the contract"
        assert outcome(text) == expected, f"case {i}: {text}"


def test_the_cases_cover_the_rules() -> None:
    """The recorded outcomes hold valid bodies and every validator's refusals (so that the
    comparison above pins each rule, not only the happy path)."""
    recorded = json.loads(RECORD.read_text())
    messages = [err[2] for _, errors in recorded for err in errors]
    assert sum(1 for _, errors in recorded if not errors) > CASES // 10
    for needle in (
        "presence must be 0 or 1",
        "row 0 is the ego vehicle",
        "required for env 'roundabout'",
        "is not below lanes_count",
        "entries but kinematics has",
        "is not a lane of a",
        "disagrees with vehicle_lanes[0]",
        "is off a",
        "kinematics: row",
        "disagrees with ego at y",
        "disagrees with row",
        "Input should be less than or equal to 100000",
        "List should have at least 5 items",
        "Input should be a valid number",
    ):
        assert any(needle in m for m in messages), needle


if __name__ == "__main__":
    import oracle_service

    print("recording from", oracle_service.__file__, file=sys.stderr)
    RECORD.write_text(
        json.dumps([[_digest(t), outcome(t)] for t in cases()], separators=(",", ":")) + "\n"
    )
