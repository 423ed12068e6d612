"""``trainer.evaluate`` on runs of any arm (``--runs``), with the shield (``--shield``), and on
a committed model directory (``model.zip`` and ``config.json`` only, no Monitor logs)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from oracle_service.contract.schemas import ACTION_NAMES
from tests.trainer.test_evaluate import ENV, make_run, read_csv
from trainer.evaluate import main, parse_args
from trainer.evaluation.driving import evaluate
from trainer.evaluation.runs import group_runs

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = ROOT / "results" / "models" / "thesis" / "highway-rl-s0"
IDLE, FASTER = ACTION_NAMES.index("IDLE"), ACTION_NAMES.index("FASTER")


def _named(run: Path, **fields: Any) -> Path:
    """``run`` with ``fields`` added to its config.json (as a newer trainer writes it)."""
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, **fields}))
    return run


@pytest.fixture(scope="module")
def arm_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("arm-runs")
    return {
        "old rl": make_run(root, "old-rl", "none", 0),  # no arm, no method: by its shaping
        "old rl+llm": make_run(root, "old-shaped", "oracle", 0),
        "jsrl": _named(make_run(root, "jsrl", "none", 1), arm="rl+jsrl", method="rl+jsrl"),
        "combo": _named(make_run(root, "combo", "oracle", 2), method="rl+llm+dqfd+shield"),
    }


@pytest.mark.slow  # arm_runs trains a DQN per arm
def test_runs_of_any_arm_are_grouped_by_their_config_json(arm_runs):
    groups = group_runs(
        [], [arm_runs["old rl+llm"]], [arm_runs[k] for k in ("jsrl", "old rl", "combo")]
    )
    assert {p: [r.name for r in rs] for p, rs in groups.items()} == {
        "rl+llm": ["old-shaped"],
        "rl+jsrl": ["jsrl"],
        "rl": ["old-rl"],
        "rl+llm+dqfd+shield": ["combo"],
    }
    options = parse_args(["--runs", str(arm_runs["jsrl"]), str(arm_runs["old rl"])])
    assert options.policy_list(groups) == ["rl", "llm", "rl+llm", "rl+jsrl", "rl+llm+dqfd+shield"]
    options = parse_args(["--runs", str(arm_runs["jsrl"]), "--policies", "rl+jsrl,rl"])
    assert options.policy_list(groups) == ["rl", "rl+jsrl"]
    options = parse_args(["--runs", str(arm_runs["jsrl"]), "--policies", "rl+dqfd"])
    with pytest.raises(ValueError, match=r"\['rl\+dqfd'\] are not policies of the runs given"):
        options.policy_list(groups)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--policies", "rl+jsrl"], "choose from rl,llm,rl+llm (or the policies of --runs)"),
        (["--policies", "rl+llm"], "policy rl+llm needs --rl-llm RUN [RUN ...] (or --runs)"),
    ],
)
def test_a_policy_of_no_run_is_refused_on_the_command_line(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        parse_args(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


class _MarksFaster:
    """An oracle whose answer is IDLE and marks FASTER unsafe in every state."""

    def __init__(self) -> None:
        self.asked = 0

    def _answer(self) -> dict[str, Any]:
        self.asked += 1
        return {"action": IDLE, "action_name": "IDLE", "unsafe": ["FASTER"]}

    def recommend(self, body: Mapping[str, Any]) -> dict[str, Any]:
        return self._answer()

    def recommend_batch(self, bodies: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
        return [self._answer() for _ in bodies]


class _AlwaysFaster:
    name = "faster"

    def act(self, observations: np.ndarray, recommendations: Sequence[Any]) -> np.ndarray:
        return np.full(len(observations), FASTER, dtype=np.int64)


@pytest.mark.parametrize("shield", [False, True])
def test_the_shield_replaces_every_marked_action_and_counts_it(shield):
    client: Any = _MarksFaster()
    results = evaluate(
        {"faster": _AlwaysFaster()}, ENV, episodes=2, seed0=7, client=client, batch=2, shield=shield
    )
    assert len(results) == 2
    for r in results:
        assert r.decisions >= 1
        if shield:  # every FASTER was marked: replaced by the recommendation, IDLE
            assert r.shield_interventions == r.decisions and set(r.actions) == {IDLE}
            assert r.agreement == 1.0
        else:
            assert r.shield_interventions == 0 and set(r.actions) == {FASTER}
            assert r.agreement == 0.0


@pytest.mark.integration
def test_evaluate_runs_of_any_arm_with_the_shield(oracle_server, arm_runs, tmp_path, capsys):
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    out = tmp_path / "eval"
    argv = ["--runs", str(arm_runs["jsrl"]), str(arm_runs["combo"]), str(arm_runs["old rl"])]
    argv += ["--oracle-url", server.url, "--episodes", "2", "--videos", "0", "--shield"]
    argv += ["--out", str(out), "--smooth", "2"]
    assert main(argv) == 0
    assert "shield interventions per episode" in capsys.readouterr().out
    rows = read_csv(out / "results.csv")
    assert [row["policy"] for row in rows] == ["rl", "llm", "rl+jsrl", "rl+llm+dqfd+shield"]
    assert all(float(row["shield_interventions"]) >= 0 for row in rows)
    episodes = read_csv(out / "episodes.csv")
    assert len(episodes) == 4 * 2
    for row in episodes:
        assert 0 <= int(row["shield_interventions"]) <= int(row["decisions"])
    md = (out / "results.md").read_text()
    assert "- shield: on" in md and "- rl+jsrl runs: " in md
    assert (out / "learning_curves.png").is_file()


@pytest.mark.integration
def test_a_committed_model_directory_evaluates_as_documented(
    oracle_server, arm_runs, tmp_path, capsys
):
    """RESULTS.md's re-evaluation command on a committed model (``model.zip`` and
    ``config.json``, no ``monitor/``) drove every episode, then ended in FileNotFoundError
    before any CSV was written; the learning curves are now drawn for the runs with Monitor
    logs and left out with a note for the others."""
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    committed = tmp_path / "models" / "highway-rl-s0"
    committed.mkdir(parents=True)
    for name in ("model.zip", "config.json"):
        shutil.copyfile(COMMITTED / name, committed / name)
    out = tmp_path / "eval"
    argv = ["--rl", str(committed), "--rl-llm", str(arm_runs["old rl+llm"])]
    argv += ["--oracle-url", server.url, "--episodes", "1", "--seed0", "2000000"]
    argv += ["--videos", "0", "--env-config", '{"duration": 3}', "--out", str(out)]
    assert main(argv) == 0
    rows = read_csv(out / "results.csv")
    assert [row["policy"] for row in rows] == ["rl", "llm", "rl+llm"]
    assert len(read_csv(out / "episodes.csv")) == 3
    md = (out / "results.md").read_text()
    assert f"No learning curve for `{committed}`: no SB3 Monitor log" in md
    assert str(arm_runs["old rl+llm"]) not in md.split("No learning curve for")[1]
    assert (out / "learning_curves.png").is_file()  # the rl+llm run's curve
    assert "![learning_curves](learning_curves.png)" in md
    # Without any run that has Monitor logs: no curve at all, the note, and every CSV.
    out = tmp_path / "eval-committed-only"
    argv = ["--rl", str(committed), "--policies", "rl", "--oracle-url", server.url]
    argv += ["--episodes", "1", "--videos", "0", "--env-config", '{"duration": 3}']
    assert main([*argv, "--out", str(out)]) == 0
    assert not (out / "learning_curves.png").exists()
    assert (out / "results.csv").is_file() and (out / "episodes.csv").is_file()
    assert "No learning curve for" in (out / "results.md").read_text()
