"""The batch safety analysis (``heuristic.safety_arrays``) against the per-item one: for every
observation, the same gaps to the last bit and the same unsafe names as
``unsafe_actions(analyse(observation))``.

On thousands of random highway requests (1..15 rows, padding rows anywhere, with or without
values in them, 1..10 lanes, the ego's lane given, implied by ``vehicle_lanes`` or read off its
position, the ego mid lane change, backwards, standing, vehicles on a coarse grid so that gaps tie
and land on the limits), and on states recorded from highway-env (2 to 5 lanes, random driving);
through :meth:`Query.derive_unsafe` on batches that mix both envs (the roundabout's answer is its
scene's), and with the rows a surrogate stacked.
"""

from __future__ import annotations

import math

import gymnasium as gym
import highway_env  # noqa: F401 - registers the envs
import numpy as np
import pytest

from oracle_service.contract.schemas import (
    ACTION_NAMES,
    LANE_WIDTH,
    MAX_LANES,
    MAX_ROWS,
    ActionName,
    Observation,
)
from oracle_service.domain.features import Batch
from oracle_service.domain.heuristic.corridor import own_band
from oracle_service.domain.heuristic.safety import (
    LIMITS,
    _future_gap,
    highway_gaps,
    unsafe_actions,
)
from oracle_service.domain.scene import Scene, analyse
from oracle_service.domain.stacked import Stacked
from oracle_service.links.base import VECTOR_MIN, Query
from oracle_service.links.safety_arrays import (
    Ego,
    Near,
    _ego,
    _future_gaps,
    _gaps,
    _near,
    highway_unsafe,
)
from trainer.observation import OracleObserver


def random_highway(rng: np.random.Generator) -> Observation:
    """A valid highway request, drawn to reach every branch of the analysis."""
    lanes = int(rng.integers(1, MAX_LANES + 1))
    ego_lane = int(rng.integers(lanes))
    grid = rng.random() < 0.4  # values on a coarse grid: exact ties and limits
    pick = (lambda lo, hi: round(float(rng.uniform(lo, hi)) * 2) / 2) if grid else rng.uniform
    offset = float(rng.normal(0, 0.5)) if rng.random() < 0.7 else float(pick(-2.4, 2.4))
    ego_y = min(max(ego_lane * LANE_WIDTH + offset, -2.4), (lanes - 1) * LANE_WIDTH + 2.4)
    speed = float(pick(-5, 40))
    if rng.random() < 0.1:
        speed = float(rng.choice([0.0, 0.05, 0.1, -0.0]))
    lateral = 0.0 if rng.random() < 0.6 else float(pick(-3, 3))
    rows = [[1.0, float(rng.uniform(0, 900)), ego_y, speed, lateral]]
    vehicle_lanes = [ego_lane]  # may differ from the lane nearest to ego_y
    for _ in range(int(rng.integers(0, MAX_ROWS))):
        if rng.random() < 0.15:  # padding: what it holds is ignored
            rows.append([0.0] * 5 if rng.random() < 0.5 else [0.0, *rng.normal(0, 30, 4).tolist()])
            vehicle_lanes.append(-1)
            continue
        lane = int(rng.integers(lanes))
        y = lane * LANE_WIDTH + float(rng.uniform(-2.4, 2.4) if rng.random() < 0.3 else 0.0)
        dx = float(pick(-12, 12)) if rng.random() < 0.3 else float(pick(-80, 140))
        dvy = 0.0 if rng.random() < 0.6 else float(rng.normal(0, 1.0))
        rows.append([1.0, dx, y - ego_y, float(pick(-15, 10)), dvy])
        vehicle_lanes.append(lane)
    body: dict = {"env": "highway", "kinematics": rows}
    if lanes != 4 or rng.random() < 0.5:
        body["lanes_count"] = lanes
    given = rng.random()
    if given < 0.3:
        body["vehicle_lanes"] = vehicle_lanes
    elif given < 0.6:
        body["ego_lane"] = vehicle_lanes[0]
    return Observation.model_validate(body)


def recorded(lanes: int, steps: int, seed: int) -> list[Observation]:
    """Observations of random driving on highway-fast-v0, as a trainer sends them."""
    env = gym.make("highway-fast-v0", config={"lanes_count": lanes, "vehicles_density": 1.5})
    env.reset(seed=seed)
    observer = OracleObserver(env)
    rng = np.random.default_rng(seed)
    out, action = [], None
    for _ in range(steps):
        out.append(Observation.model_validate(observer.observe(action)))
        action = int(rng.integers(5))
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    env.close()
    return out


def recorded_roundabout(steps: int, seed: int) -> list[Observation]:
    env = gym.make("roundabout-v0")
    env.reset(seed=seed)
    observer = OracleObserver(env)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        out.append(Observation.model_validate(observer.observe(None)))
        _, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        if terminated or truncated:
            env.reset()
    env.close()
    return out


def assert_ingredients(
    observations: list[Observation], scenes: list[Scene], ego: Ego, near: Near
) -> None:
    """What the gaps are made of, to the last bit: the ego as the scene has it, and every
    vehicle within reach with the scene's speed."""
    for k, scene in enumerate(scenes):
        low, high, _ = own_band(scene)
        assert (ego.speed[k], ego.lateral[k], ego.y[k]) == (
            scene.ego_speed,
            scene.ego_speed * math.sin(scene.ego_heading),
            scene.ego_position[1],
        ), observations[k]
        assert (ego.lane[k], ego.lanes[k], ego.low[k], ego.high[k]) == (
            scene.ego_lane,
            scene.lanes_count,
            low,
            high,
        ), observations[k]
    speeds = {(k, v.row): v.speed for k, s in enumerate(scenes) for v in s.vehicles}
    for k, row, speed in zip(near.item, near.row, near.speed, strict=True):
        assert speeds[(int(k), int(row))] == speed, observations[k]


def assert_same(observations: list[Observation]) -> None:
    """Gaps bit for bit and names, batch against item by item (in batches of several sizes)."""
    scenes = [analyse(o) for o in observations]
    expected_gaps = np.array([highway_gaps(s) for s in scenes])
    rows = Batch.of(observations).rows
    ego = _ego(Stacked.of(observations, rows))
    assert_ingredients(observations, scenes, ego, _near(ego, rows, LIMITS))
    gaps = _gaps(ego, rows, LIMITS)
    differ = np.flatnonzero((gaps != expected_gaps).any(axis=1))
    assert len(differ) == 0, (
        f"{len(differ)} of {len(observations)} differ, the first: "
        f"{observations[differ[0]].model_dump()} {gaps[differ[0]]} {expected_gaps[differ[0]]}"
    )
    expected = [unsafe_actions(s) for s in scenes]
    for size in (1, 7, 256, len(observations)):
        got: list[list[ActionName]] = []
        for start in range(0, len(observations), size):
            got += highway_unsafe(observations[start : start + size])
        assert got == expected


def test_future_gaps_are_the_per_item_ones_to_the_last_bit() -> None:
    """Element by element on random vehicles, the convex cases with an interior minimum (an
    exp and a log each) among them."""
    rng = np.random.default_rng(4)
    n = 200_000
    v = rng.uniform(0, 35, n)
    v[::7] = 0.0
    target = np.where(rng.random(n) < 0.5, v + 3.4, np.maximum(v - 3.4, 0.0))
    target[::5] = v[::5]
    w = np.where(rng.random(n) < 0.5, rng.uniform(0, 40, n), (v + target) / 2)  # between
    gap = rng.uniform(-5, 80, n)
    ahead = rng.random(n) < 0.5
    horizon = np.where(ahead, 2.5, 1.5)
    lag = LIMITS.speed_lag
    e = np.exp(-horizon / lag)  # what the caller passes: math's, as below
    e[ahead], e[~ahead] = math.exp(-2.5 / lag), math.exp(-1.5 / lag)
    got = _future_gaps(gap, w, ahead, v, target, horizon, e, lag)
    columns = (gap, w, ahead, v, target, horizon)
    expected = [
        _future_gap(g, w_, a, v_, t, h, lag)
        for g, w_, a, v_, t, h in zip(*(c.tolist() for c in columns), strict=True)
    ]
    assert got.tolist() == expected
    sign = np.where(ahead, 1.0, -1.0)
    ratio = (w - target) / np.where(v != target, v - target, 1.0)
    interior = (sign * (v - target) > 0.0) & (e < ratio) & (ratio < 1.0)
    assert interior.sum() > 20_000


def test_random_requests_get_the_per_item_answers() -> None:
    rng = np.random.default_rng(27)
    many = [random_highway(rng) for _ in range(4000)]
    # The draw reaches what it is for: every count of unsafe actions, all five left out of
    # one, lane changes off the road, a standing and a lane-changing ego.
    counts = {len(unsafe_actions(analyse(o))) for o in many}
    assert counts == {0, 1, 2, 3, 4}
    assert any(o.kinematics[0][4] != 0.0 for o in many)
    assert any(abs(o.kinematics[0][3]) <= 0.1 for o in many)
    assert {o.road_lanes for o in many} == set(range(1, MAX_LANES + 1))
    assert_same(many)


@pytest.mark.parametrize("lanes", [2, 3, 4, 5])
def test_recorded_highway_states_get_the_per_item_answers(lanes: int) -> None:
    states = recorded(lanes, 100, seed=lanes)
    assert any(unsafe_actions(analyse(o)) for o in states)
    assert_same(states)


def test_a_batch_of_both_envs_is_analysed_as_each_item_alone() -> None:
    """Scene-less highway queries are analysed together, without building their scenes; the
    roundabout's (and any query with a scene already) from the scene."""
    rng = np.random.default_rng(5)
    highway = [random_highway(rng) for _ in range(3 * VECTOR_MIN)]
    roundabout = recorded_roundabout(40, seed=1)
    mixed = [o for pair in zip(highway, roundabout, strict=False) for o in pair] + highway[40:]
    queries = [Query.of(o, "heuristic") for o in mixed]
    queries[0].scene  # noqa: B018 - a query whose scene a link built already
    Query.derive_unsafe(queries)
    for query in queries:
        assert query.unsafe == unsafe_actions(analyse(query.observation))
    assert [q._scene is None for q in queries] == [
        i > 0 and q.observation.env == "highway" for i, q in enumerate(queries)
    ]
    assert any(q.unsafe for q in queries if q.observation.env == "roundabout")
    # A few alone are not worth numpy's calls: they are analysed from their scenes.
    few = [Query.of(o, "heuristic") for o in highway[: VECTOR_MIN - 1]]
    Query.derive_unsafe(few)
    assert all(q._scene is not None for q in few)


def test_the_batch_a_surrogate_stacked_is_used_as_it_is() -> None:
    rng = np.random.default_rng(8)
    many = [random_highway(rng) for _ in range(64)]
    stack = Stacked.of(many)
    np.testing.assert_array_equal(stack.rows, Batch.of(many).rows)
    queries = [Query.of(o, "heuristic") for o in many]
    for k, query in enumerate(queries):
        query.source = (stack, k)
    kept = [q.source for q in queries]
    assert Stacked.gather(kept) is stack  # the whole batch in its order: as is
    Query.derive_unsafe(queries)
    assert [q.unsafe for q in queries] == [unsafe_actions(analyse(o)) for o in many]
    # Part of the batch, or observations of two batches: the right ones, in the queries' order.
    some = Stacked.gather([kept[k] for k in (5, 2, 40)])
    assert some is not None and list(some) == [many[5], many[2], many[40]]
    np.testing.assert_array_equal(some.rows, stack.rows[[5, 2, 40]])
    other = Stacked.of(many[:3])
    mixed = Stacked.gather([(stack, 9), (other, 1), (stack, 0)])
    assert mixed is not None and list(mixed) == [many[9], many[1], many[0]]
    np.testing.assert_array_equal(mixed.rows, stack.rows[[9, 1, 0]])  # other's 1 is many[1]
    np.testing.assert_array_equal(mixed.ego_lane, stack.ego_lane[[9, 1, 0]])
    assert Stacked.gather([None, *kept[1:]]) is None
    # A query kept beyond its request (the teacher queue's) lets go of the batch.
    queries[0].detach()
    assert queries[0].source is None and queries[0].observation is many[0]


def test_names_are_in_action_order_never_all_five_and_not_shared() -> None:
    rng = np.random.default_rng(2)
    names = highway_unsafe([random_highway(rng) for _ in range(500)])
    assert all(n == sorted(n, key=ACTION_NAMES.index) and len(n) < 5 for n in names)
    assert len({id(n) for n in names}) == len(names)  # each answer its own list


def test_only_the_highway_is_analysed_here() -> None:
    (ring,) = recorded_roundabout(1, seed=0)
    with pytest.raises(ValueError, match="highway"):
        highway_unsafe([ring])
