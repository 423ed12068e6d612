"""The batch route's stacked read (issue 27, item 7): a batch of random observations, edge cases
included (no other vehicle, padding rows, no ``vehicle_lanes`` or ``ego_lane``, ``lanes_count``
left out or null, every last action and prompt variant, roundabout items), is answered item for
item, field for field, as each observation is answered alone by ``/recommend`` (the contract's
reader, a scene per observation), on the surrogate's chains; the reader's observations are the
contract's; a batch the surrogate answers builds none of its observations. In process: the app
on the test's event loop, no server."""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import pytest

from oracle_service.contract.body import validate_body
from oracle_service.contract.schemas import (
    ACTION_NAMES,
    LANE_WIDTH,
    MAX_LANES,
    MAX_ROWS,
    BatchRequest,
    Observation,
)
from oracle_service.domain.chain import ChainConfig
from oracle_service.domain.heuristic.safety import unsafe_actions
from oracle_service.domain.scene import analyse
from oracle_service.domain.stacked import Stacked
from oracle_service.http.batch_body import read_batch
from oracle_service.links.safety_arrays import stacked_unsafe
from oracle_service.links.surrogate import SurrogateLink
from tests.helpers.app import async_app
from tests.oracle_service.test_chain import make_chain

pytestmark = pytest.mark.anyio
ADMIN = {"X-Admin-Key": "adm"}


def random_body(rng: random.Random) -> dict[str, Any]:
    """A valid observation's JSON, drawn to reach the edge cases of the module docstring."""
    if rng.random() < 0.05:
        return {
            "env": "roundabout",
            "kinematics": [[1.0, 2.0, 50.0, 0.0, -8.0], [1.0, 13.2, -13.5, -11.6, 17.5]],
            "ego_lane": 0,
            "vehicle_lanes": [0, 1],
            "lanes_count": 2,
        }
    lanes = rng.randint(1, MAX_LANES) if rng.random() < 0.5 else 4
    ego_lane = rng.randrange(lanes)
    ego_y = min(max(ego_lane * LANE_WIDTH + rng.gauss(0, 0.5), -2.4), (lanes - 1) * 4 + 2.4)
    speed = rng.choice([rng.uniform(-5, 40), rng.uniform(15, 30), 0.0, 0.05])
    lateral = 0.0 if rng.random() < 0.6 else rng.uniform(-3, 3)
    rows = [[1.0, rng.uniform(0, 900), ego_y, speed, lateral]]
    listed = [ego_lane]
    for _ in range(0 if rng.random() < 0.1 else rng.randrange(MAX_ROWS)):
        if rng.random() < 0.15:  # padding: zeros, or numbers that are ignored
            rows.append([0.0] * 5 if rng.random() < 0.5 else [0.0, 3.5, -1.25, 7.0, 2.0])
            listed.append(-1)
            continue
        lane = rng.randrange(lanes)
        y = lane * LANE_WIDTH + (rng.uniform(-2.4, 2.4) if rng.random() < 0.3 else 0.0)
        dx = rng.uniform(-12, 12) if rng.random() < 0.3 else rng.uniform(-80, 140)
        dvy = 0.0 if rng.random() < 0.6 else rng.gauss(0, 1.0)
        rows.append([1.0, dx, y - ego_y, rng.uniform(-15, 10), dvy])
        listed.append(lane)
    if rng.random() < 0.2:  # integers where floats are expected
        rows[0][0] = 1
    body: dict[str, Any] = {"env": "highway", "kinematics": rows}
    count = rng.random()
    if lanes != 4 or count < 0.4:
        body["lanes_count"] = lanes
    elif count < 0.6:
        body["lanes_count"] = None  # as left out: the env's default
    given = rng.random()
    if given < 0.3:
        body["vehicle_lanes"] = listed
    elif given < 0.6:
        body["ego_lane"] = ego_lane
    elif given < 0.7:
        body["ego_lane"] = None
    last = rng.random()
    if last < 0.7:
        body["last_action"] = rng.choice(ACTION_NAMES)
    elif last < 0.8:
        body["last_action"] = None
    if rng.random() < 0.2:
        body["prompt"] = rng.choice(["full", "no_verification", "minimal"])
    return body


def random_bodies(count: int, seed: int) -> list[dict[str, Any]]:
    rng = random.Random(seed)
    bodies = [random_body(rng) for _ in range(count)]
    for body in bodies:
        Observation.model_validate(body)  # each one valid
    return bodies


def without_latency(answer: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in answer.items() if k != "latency_ms"}


def test_the_stacked_observations_are_the_contracts() -> None:
    import oracle_service.domain.features  # noqa: F401 - numpy loaded: the reader's fast way

    bodies = random_bodies(400, seed=1)
    text = json.dumps({"items": bodies}).encode()
    read = read_batch(text).items
    assert isinstance(read, Stacked)  # the fast path
    contract = validate_body(text, BatchRequest).items
    assert [(o.model_dump_json(), sorted(o.model_fields_set)) for o in read] == [
        (o.model_dump_json(), sorted(o.model_fields_set)) for o in contract
    ]
    # The arrays the batch's safety analysis reads give each scene's own unsafe actions.
    highway = [k for k, o in enumerate(contract) if o.env == "highway"]
    assert stacked_unsafe(read.take(highway)) == [
        unsafe_actions(analyse(contract[k])) for k in highway
    ]


async def test_a_batch_the_surrogate_answers_builds_none_of_its_observations(
    tmp_path: Path, model_file: Path
) -> None:
    bodies = [b for b in random_bodies(120, seed=2) if b["env"] == "highway"]
    stack = read_batch(json.dumps({"items": bodies}).encode()).items
    assert isinstance(stack, Stacked)
    surrogate = SurrogateLink()
    surrogate.load(model_file)
    chain, _cache = make_chain(tmp_path, ["surrogate", "heuristic"], surrogate=surrogate)
    config = ChainConfig(("surrogate", "heuristic"), surrogate_min_confidence=0.0)
    answers = await chain.recommend_many(stack, config)
    assert {a.source for a in answers} == {"surrogate"}
    assert stack._items == [None] * len(bodies)  # not one observation built
    alone = [unsafe_actions(analyse(Observation.model_validate(b))) for b in bodies]
    assert [a.unsafe for a in answers] == alone


async def test_a_batch_answers_each_item_as_it_is_answered_alone(
    tmp_path: Path, model_file: Path
) -> None:
    bodies = random_bodies(200, seed=3)
    async with async_app(
        tmp_path, chain="surrogate,heuristic", surrogate_path=model_file, admin_key="adm"
    ) as (http, _app):
        chains = [
            (["surrogate", "heuristic"], 0.6),  # some go on to the heuristic
            (["cache", "surrogate", "heuristic"], 0.6),  # a cache first: every key is built
        ]
        sources: set[str] = set()
        for chain, threshold in chains:
            put = {"chain": chain, "surrogate_min_confidence": threshold}
            assert (await http.put("/backend", json=put, headers=ADMIN)).status_code == 200
            batch: list[dict[str, Any]] = []
            for start in range(0, len(bodies), 100):
                reply = await http.post(
                    "/recommend/batch", json={"items": bodies[start : start + 100]}
                )
                assert reply.status_code == 200, reply.text
                batch += reply.json()["items"]
            alone = [(await http.post("/recommend", json=b)).json() for b in bodies]
            assert [without_latency(a) for a in batch] == [without_latency(a) for a in alone]
            sources |= {a["source"] for a in batch}
        assert sources == {"surrogate", "heuristic", "cache"}
