"""The feature vectors: hand-made scenes with known answers, shapes, and the raw layout."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from oracle_service.contract.schemas import Observation
from oracle_service.domain.features import FAR, FEATURE_NAMES, MAX_HEADWAY, Batch, features
from surrogate.errors import DatasetUnreadable
from surrogate.features import batch_of


def obs(rows: list[list[float]], lanes: int = 4, last: str | None = None) -> Observation:
    body: dict = {"env": "highway", "kinematics": rows, "lanes_count": lanes}
    if last:
        body["last_action"] = last
    return Observation.model_validate(body)


def scene_row(*observations: Observation) -> list[dict[str, float]]:
    X = features(Batch.of(list(observations)), "scene")
    names = FEATURE_NAMES["scene"]
    return [dict(zip(names, row, strict=True)) for row in X]


def test_names_match_the_columns() -> None:
    o = obs([[1, 100, 4, 25, 0]])
    for name in ("raw", "scene"):
        X = features(Batch.of([o]), name)
        assert X.shape == (1, len(FEATURE_NAMES[name]))
        assert np.isfinite(X).all()
    assert len(FEATURE_NAMES["raw"]) == 50


def test_raw_is_the_first_ten_rows_flattened_and_padded() -> None:
    rows = [[1, 100, 4, 25, 0], [1, 20, 0, -3, 0], [1, -15, 4, 2, 0.5]]
    X = features(Batch.of([obs(rows)]), "raw")[0]
    assert X[:15].tolist() == [v for r in rows for v in r]
    assert X[15:].tolist() == [0.0] * 35  # missing rows are zeros, as highway-env pads them


def test_leader_and_follower_in_the_ego_lane() -> None:
    # Ego in lane 1 at 25 m/s; a car 30 m ahead 5 m/s slower; one 20 m behind 2 m/s faster.
    (f,) = scene_row(obs([[1, 100, 4, 25, 0], [1, 30, 0, -5, 0], [1, -20, 0, 2, 0]]))
    assert f["ego_lane"] == 1 and f["ego_speed"] == 25
    assert f["current_lead_gap"] == pytest.approx(25.0)  # 30 m centre to centre - 5 m length
    assert f["current_lead_dv"] == -5
    assert f["current_lead_inv_ttc"] == pytest.approx(5 / 25)
    assert f["current_lead_drac"] == pytest.approx(25 / (2 * 25))
    assert f["current_lead_headway"] == pytest.approx(25 / 25)
    assert f["current_follow_gap"] == pytest.approx(15.0)
    assert f["current_follow_inv_ttc"] == pytest.approx(2 / 15)
    assert f["current_follow_headway"] == pytest.approx(15 / 27)
    # The lane allows the leader's speed plus its gap spread over five seconds.
    assert f["current_speed"] == pytest.approx(20 + 25 / 5)
    assert f["current_ahead"] == 1
    # Nobody in the neighbouring lanes: far, not closing.
    assert f["left_exists"] == 1 and f["left_lead_gap"] == FAR and f["left_lead_inv_ttc"] == 0
    assert f["right_follow_headway"] == MAX_HEADWAY


def test_lanes_off_the_road_do_not_exist() -> None:
    (left_edge,) = scene_row(obs([[1, 0, 0, 20, 0], [1, 20, 4, 0, 0]], lanes=3))
    assert left_edge["left_exists"] == 0 and left_edge["left_ahead"] == 0
    assert left_edge["right_exists"] == 1 and left_edge["right_lead_gap"] == pytest.approx(15)
    (right_edge,) = scene_row(obs([[1, 0, 8, 20, 0], [1, 20, -4, 0, 0]], lanes=3))
    assert right_edge["right_exists"] == 0
    assert right_edge["left_lead_gap"] == pytest.approx(15)


def test_a_car_cutting_in_counts_in_the_ego_path() -> None:
    # A car in the left lane 20 m ahead moving right at 3 m/s: in a second it is 1 m from the
    # ego's lane centre, so it is the ego's leader already.
    rows = [[1, 0, 4, 25, 0], [1, 20, -4, 0, 3]]
    (f,) = scene_row(obs(rows))
    assert f["current_lead_gap"] == pytest.approx(15)
    # The same car not moving sideways stays out of the ego's path.
    (g,) = scene_row(obs([[1, 0, 4, 25, 0], [1, 20, -4, 0, 0]]))
    assert g["current_lead_gap"] == FAR and g["left_lead_gap"] == pytest.approx(15)


def test_second_vehicle_ahead_and_last_action() -> None:
    rows = [[1, 0, 4, 25, 0], [1, 50, 0, -1, 0], [1, 20, 0, -2, 0]]
    (f,) = scene_row(obs(rows, last="LANE_LEFT"))
    assert f["current_lead_gap"] == pytest.approx(15)  # the nearer one, whatever its row
    assert f["current_lead2_gap"] == pytest.approx(45) and f["current_lead2_dv"] == -1
    assert f["last_LANE_LEFT"] == 1 and f["last_none"] == 0
    (g,) = scene_row(obs(rows))
    assert g["last_none"] == 1 and sum(v for k, v in g.items() if k.startswith("last_")) == 1


def test_a_batch_equals_its_rows_alone() -> None:
    rng = np.random.default_rng(3)
    many = []
    for _ in range(30):
        lane = int(rng.integers(4))
        others = [
            [1, float(rng.uniform(-50, 50)), 4.0 * (int(rng.integers(4)) - lane),
             float(rng.uniform(-5, 5)), 0]
            for _ in range(int(rng.integers(0, 8)))
        ]  # fmt: skip
        many.append(obs([[1, 0, 4.0 * lane, 20 + 5 * rng.random(), 0], *others]))
    together = features(Batch.of(many), "scene")
    alone = np.vstack([features(Batch.of([o]), "scene") for o in many])
    np.testing.assert_array_equal(together, alone)
    assert not math.isnan(together.sum())


def random_request(rng: np.random.Generator) -> Observation:
    """A valid request of either env: 1..15 rows (some of them padding), any lane count, any
    last action."""
    env = "highway" if rng.random() < 0.6 else "roundabout"
    lanes = int(rng.integers(1, 6)) if env == "highway" else 2
    ego_lane = int(rng.integers(lanes))
    n = int(rng.integers(1, 16))
    rows = [[1.0, float(rng.uniform(0, 400)), 4.0 * ego_lane + float(rng.normal(0, 0.4)),
             float(rng.uniform(0, 35)), float(rng.normal(0, 0.5))]]  # fmt: skip
    vehicle_lanes = [ego_lane]
    for _ in range(n - 1):
        if rng.random() < 0.2:  # padding, as highway-env sends it
            rows.append([0.0] * 5)
            vehicle_lanes.append(-1)
            continue
        lane = int(rng.integers(lanes))
        rows.append([1.0, float(rng.uniform(-80, 120)), 4.0 * (lane - ego_lane),
                     float(rng.uniform(-10, 8)), float(rng.normal(0, 0.3))])  # fmt: skip
        vehicle_lanes.append(lane)
    body: dict = {"env": env, "kinematics": rows, "lanes_count": lanes}
    if env == "roundabout":
        body |= {"ego_lane": ego_lane, "vehicle_lanes": vehicle_lanes}
    last = int(rng.integers(-1, 5))
    if last >= 0:
        body["last_action"] = ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER"][last]
    return Observation.model_validate(body)


def test_a_batch_is_stacked_and_featured_as_each_observation_alone() -> None:
    """The batch's arrays are built at once over all its rows: they equal each observation's
    own, stacked (rows padded with zeros to 15), on both envs and both feature sets."""
    rng = np.random.default_rng(11)
    many = [random_request(rng) for _ in range(400)]
    assert {o.env for o in many} == {"highway", "roundabout"}
    batch = Batch.of(many)
    expected = np.zeros((len(many), 15, 5))
    for i, o in enumerate(many):
        expected[i, : len(o.kinematics)] = o.kinematics
    np.testing.assert_array_equal(batch.rows, expected)
    assert batch.lanes_count.tolist() == [o.road_lanes for o in many]
    for name in ("raw", "scene"):
        together = features(batch, name)
        alone = np.vstack([features(Batch.of([o]), name) for o in many])
        np.testing.assert_array_equal(together, alone)
        assert np.isfinite(together).all()


def test_unknown_feature_set() -> None:
    with pytest.raises(ValueError, match="unknown feature set 'pixels'"):
        features(Batch.of([obs([[1, 0, 0, 20, 0]])]), "pixels")


@pytest.mark.parametrize("lanes", [None, "absent"])
def test_a_dataset_row_is_read_as_the_oracle_reads_the_request(lanes) -> None:
    """A row without ``lanes_count``, or with ``null`` (as the oracle logs such a request), has
    the env's default lanes, the numbers the oracle's surrogate link computes for it."""
    rows = [[1, 100, 12, 25, 0], [1, 20, -4, -3, 0]]
    body: dict = {"env": "highway", "kinematics": rows}
    if lanes is None:
        body["lanes_count"] = None
    served = features(Batch.of([Observation.model_validate(body)]), "scene")
    assert (features(batch_of([json.dumps(body)]), "scene") == served).all()
    assert scene_row(obs(rows, lanes=4))[0]["lanes_count"] == 4


def test_a_dataset_row_the_oracle_refuses_is_named() -> None:
    good = json.dumps({"env": "highway", "kinematics": [[1, 100, 4, 25, 0]]})
    bad = json.dumps({"env": "highway", "kinematics": [[1, 100, 4]]})
    with pytest.raises(DatasetUnreadable, match=r"observation 1 is not a request the oracle"):
        batch_of([good, bad])
