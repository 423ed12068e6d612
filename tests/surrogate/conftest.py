"""A small labeled dataset without the simulator: random highway scenes labeled by the heuristic.

Rows look exactly like those of ``surrogate.dataset`` (same columns, wire-contract observation
JSON), so the pipeline, the report and the model file are tested on the real format in seconds.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from oracle_service.contract.schemas import Action, Observation
from oracle_service.domain.heuristic import decide
from oracle_service.domain.scene import analyse

ACTIONS = [a.name for a in Action]


def random_observation(rng: np.random.Generator, lanes: int = 4) -> dict[str, Any]:
    """A plausible highway observation: an ego in some lane and up to 9 others around it."""
    ego_lane = int(rng.integers(lanes))
    ego_speed = float(rng.uniform(15.0, 30.0))
    rows = [[1.0, float(rng.uniform(0, 500)), 4.0 * ego_lane + rng.normal(0, 0.3), ego_speed, 0.0]]
    for _ in range(int(rng.integers(0, 10))):
        lane = int(rng.integers(lanes))
        dx = float(rng.uniform(-60, 90))
        if abs(dx) < 6:
            dx = 6.0 * np.sign(dx or 1.0) + dx
        rows.append([1.0, dx, 4.0 * (lane - ego_lane), float(rng.uniform(-8, 6)), 0.0])
    rows += [[0.0] * 5 for _ in range(10 - len(rows))]
    last = [None, *ACTIONS][int(rng.integers(len(ACTIONS) + 1))]
    body: dict[str, Any] = {"env": "highway", "kinematics": rows, "lanes_count": lanes}
    if last is not None:
        body["last_action"] = last
    return body


def synthetic_frame(rows: int = 1200, seed: int = 0, episode_len: int = 20) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    records = []
    density = 1.0
    for i in range(rows):
        episode = i // episode_len
        if i % episode_len == 0:
            density = float(rng.uniform(0.5, 2.5))
        body = random_observation(rng)
        action = int(decide(analyse(Observation.model_validate(body))).action)
        records.append(
            {
                "episode": episode,
                "step": i % episode_len,
                "env_seed": episode,
                "vehicles_density": density,
                "initial_spacing": 1.0,
                "ego_spacing": 2.0,
                "initial_lane": 0,
                "observation": json.dumps(body),
                "policy_action": action,
                "action": action,
                "label": ACTIONS[action],
                "source": "heuristic",
                "backend": "heuristic",
            }
        )
    return pd.DataFrame(records)


@pytest.fixture(scope="session")
def labeled_frame() -> pd.DataFrame:
    return synthetic_frame()


@pytest.fixture(scope="session")
def labeled_parquet(tmp_path_factory: pytest.TempPathFactory, labeled_frame: pd.DataFrame) -> Path:
    path = tmp_path_factory.mktemp("data") / "labels.parquet"
    labeled_frame.to_parquet(path, index=False)
    return path


@pytest.fixture(scope="session")
def model_file(tmp_path_factory: pytest.TempPathFactory, labeled_parquet: Path) -> Path:
    """A served-format model (random forest on scene features) fitted on the synthetic data."""
    from surrogate.fit import main

    out = tmp_path_factory.mktemp("model") / "model.skops"
    code = main(
        ["--data", str(labeled_parquet), "--features", "scene", "--model", "rf",
         "--preprocessing", "scene", "--no-density-split", "--tsne-rows", "0", "--out", str(out)]
    )  # fmt: skip
    assert code == 0 and out.is_file()
    return out
