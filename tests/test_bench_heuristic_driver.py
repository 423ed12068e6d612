"""``benchmarks.heuristic_driver`` drives through ``trainer.evaluation`` (its env, episode loop
and definitions), and decides as it did with its own loop.

``tests/data/heuristic_driver_decisions.json`` was written by the benchmark before it drove
through the evaluation (commit abe5277: its own ``run_episode`` on ``gym.make`` of the setting,
a crash read from the ego at the episode's end), recording every action its policies took: per
setting and policy, episodes of seeds 0 and 1, with the crash, the decisions, the mean speed
and the lane changes. The evaluation's episodes must be the same, action by action."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks import heuristic_driver

RECORDED = Path(__file__).parent / "data" / "heuristic_driver_decisions.json"
# Driven on seed 0 alone: the two highway drivers that never crash, whose episodes run their full
# 30 decisions (60 of the 223 recorded decisions, on the costlier setting). Two seeds, the second
# episode after the first, are driven for the other eight.
SEED_0_ONLY = ("highway heuristic", "highway keep-distance")


@pytest.mark.slow
def test_the_drivers_decide_as_they_did_with_the_benchmarks_own_episode_loop():
    recorded = json.loads(RECORDED.read_text())
    assert len(recorded) == 10  # two settings, five policies
    for key, episodes in recorded.items():
        env_name, policy = key.split()
        if key in SEED_0_ONLY:
            episodes = episodes[:1]
        results, _ = heuristic_driver.episodes_of(env_name, policy, len(episodes), 0)
        driven = [
            {"seed": r.seed, "crashed": r.crashed, "steps": r.decisions,
             "mean_speed": round(r.mean_speed, 9), "lane_changes": r.lane_changes,
             "actions": r.actions}
            for r in results
        ]  # fmt: skip
        assert driven == episodes, key
    # Some of them crash, some do not: the recorded runs tell the definitions apart.
    crashes = [e["crashed"] for episodes in recorded.values() for e in episodes]
    assert any(crashes) and not all(crashes)


@pytest.mark.slow  # the published result names the machine (uname -p)
def test_a_crash_is_traced_and_the_result_published(tmp_path, capsys, monkeypatch):
    import benchmarks._util

    monkeypatch.setattr(benchmarks._util, "RESULTS", tmp_path / "results")
    out = tmp_path / "result.json"
    code = heuristic_driver.main(["--episodes", "2", "--env", "roundabout", "--policy",
                                  "faster,idle", "--trace", "--json", str(out)])  # fmt: skip
    assert code == 0
    results = {r["policy"]: r for r in json.loads(out.read_text())["results"]}
    assert results["faster"]["crashed_seeds"] == [0, 1]  # as recorded: it crashes at once
    assert results["faster"]["success_rate"] == 0.0 and results["idle"]["success_rate"] == 1.0
    assert results["idle"]["crashed_seeds"] == [] and results["idle"]["mean_speed"] > 0
    assert (tmp_path / "results" / "heuristic_driver-roundabout-0.json").is_file()
    err = capsys.readouterr().err
    assert "crash at seed 0:" in err and "crash at seed 1:" in err
    assert "FASTER" in err.split("crash at seed 0:")[1]  # the decisions before it


def test_the_scene_oracle_answers_only_recommend_and_starts_an_episode_first():
    import httpx

    oracle = heuristic_driver.SceneOracle("idle", seed0=0)
    body = {"env": "highway", "kinematics": [[1.0, 100.0, 4.0, 25.0, 0.0]], "lanes_count": 4}
    with httpx.Client(transport=httpx.MockTransport(oracle), base_url="http://x") as raw:
        assert raw.post("/recommend", json={**body, "last_action": "IDLE"}).status_code == 409
        assert raw.get("/health").status_code == 404
    with oracle.client() as client:
        assert client.recommend(body)["action"] == 1  # IDLE
        assert client.recommend({**body, "last_action": "IDLE"})["label"] == "IDLE"
    assert oracle.episodes == 1
