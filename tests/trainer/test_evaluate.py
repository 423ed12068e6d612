"""``trainer.evaluate`` end to end: tiny DQNs trained here, a real oracle on loopback."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import imageio.v2 as imageio
import pytest
from stable_baselines3 import DQN
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor

from tests.conftest import free_port
from trainer.client import OracleClient
from trainer.envs import EnvConfig, make_env, preset
from trainer.errors import OracleUnavailable
from trainer.evaluate import (
    DQNPolicy,
    OraclePolicy,
    Run,
    RunError,
    connect,
    evaluate,
    load_run,
    main,
    resolve_env_config,
    summarize,
)

ENV = EnvConfig(duration=5)  # [s] = 5 decisions an episode
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def make_run(root: Path, name: str, shaping: str, seed: int, env: EnvConfig = ENV) -> Path:
    """A run directory as ``python -m trainer.train`` writes it, with a 60-step DQN."""
    run = root / name
    (run / "monitor").mkdir(parents=True)
    monitored = Monitor(make_env(env), filename=str(run / "monitor" / "0"))
    model = DQN(
        "MlpPolicy",
        monitored,
        learning_starts=10,
        buffer_size=500,
        policy_kwargs={"net_arch": [8]},
        seed=seed,
        device="cpu",
    )
    # A logger of no output: SB3's own, without a tensorboard_log, makes an SB3-* dir in /tmp.
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.learn(60)
    model.save(run / "model.zip")
    monitored.close()
    config = {"env": json.loads(env.to_json()), "shaping": shaping, "seed": seed, "timesteps": 60}
    (run / "config.json").write_text(json.dumps(config))
    return run


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Path]]:
    root = tmp_path_factory.mktemp("runs")
    return {
        "rl": [make_run(root, "rl-s0", "none", 0), make_run(root, "rl-s1", "none", 1)],
        "rl+llm": [make_run(root, "shaped-s0", "oracle", 0)],
    }


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.integration
def test_evaluate_all_policies_end_to_end(oracle_server, runs, tmp_path, capsys) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")

    # The Python API.
    policies = {
        "rl": [DQNPolicy.load(p) for p in runs["rl"]],
        "llm": OraclePolicy(),
        "rl+llm": [DQNPolicy.load(p) for p in runs["rl+llm"]],
    }
    with OracleClient(server.url) as client:
        results = evaluate(policies, ENV, episodes=2, seed0=1000, client=client, batch=2)
    assert len(results) == 2 * 2 + 2 + 2  # two rl runs
    for r in results:
        assert r.seed in (1000, 1001)
        assert 1 <= r.decisions <= 5
        assert r.success + r.crashed == 1
        assert 0.0 <= r.agreement <= 1.0
        assert r.speed_flips >= 0 and r.lane_changes >= 0
        assert r.mean_speed > 0
        if r.policy == "llm":
            assert r.agreement == 1.0
    summaries = {s.policy: s for s in summarize(results)}
    assert list(summaries) == ["rl", "llm", "rl+llm"]
    assert summaries["rl"].runs == 2 and summaries["rl"].episodes == 4
    for s in summaries.values():
        assert s.success_rate + s.collision_rate == pytest.approx(1.0)
        assert 0.0 <= s.success_rate <= 1.0
        assert s.flips_per_min >= 0 and s.lane_changes_per_min >= 0
    assert summaries["llm"].agreement == 1.0

    # The CLI, with one video per policy.
    out = tmp_path / "eval"
    argv = ["--env", "highway", "--rl", *map(str, runs["rl"]), "--rl-llm", str(runs["rl+llm"][0])]
    argv += ["--oracle-url", server.url, "--episodes", "2", "--seed0", "1000"]
    argv += ["--videos", "1", "--out", str(out), "--smooth", "3"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "| rl+llm |" in printed and "results.md" in printed

    rows = read_csv(out / "results.csv")
    assert [row["policy"] for row in rows] == ["rl", "llm", "rl+llm"]
    for row in rows:
        success, collision = float(row["success_rate"]), float(row["collision_rate"])
        assert success + collision == pytest.approx(1.0)
        assert 0.0 <= float(row["agreement"]) <= 1.0
        assert float(row["flips_per_min"]) >= 0
        assert not math.isnan(float(row["mean_speed"]))
    by_policy = {row["policy"]: row for row in rows}
    assert float(by_policy["llm"]["agreement"]) == 1.0
    # Seeded episodes: the oracle drives the same seeds the same way as through the API.
    assert float(by_policy["llm"]["mean_return"]) == pytest.approx(summaries["llm"].mean_return)

    episodes = read_csv(out / "episodes.csv")
    assert len(episodes) == 8
    assert {row["seed"] for row in episodes} == {"1000", "1001"}

    md = (out / "results.md").read_text()
    table = [line for line in md.splitlines() if line.startswith("| ")]
    assert len(table) == 1 + 3  # header + one row per policy
    assert "highway-fast-v0" in md and "training EnvConfig" in md
    assert "chain cache,heuristic, prompt full" in md

    pngs = sorted(out.glob("*.png"))
    assert out / "learning_curves.png" in pngs
    assert out / "bars_agreement.png" in pngs and len(pngs) == 1 + 7
    for png in pngs:
        assert png.read_bytes()[:8] == PNG_SIGNATURE, png

    videos = sorted((out / "videos").glob("*.mp4"))
    assert [v.name for v in videos] == [
        "llm_seed1000.mp4",
        "rl-llm_seed1000.mp4",
        "rl_seed1000.mp4",
    ]
    for video in videos:
        data = video.read_bytes()
        assert len(data) > 1000
        assert data[4:8] == b"ftyp", video
        with imageio.get_reader(video, format="FFMPEG") as reader:
            frames = [frame for frame in reader]  # not list(): the reader's len() is inf
        assert len(frames) > 5  # intermediate simulation steps are filmed too
        assert all(frame.mean() > 60 for frame in frames), f"{video} has blank frames"


@pytest.mark.slow  # the runs fixture trains DQNs
def test_run_without_model_zip_is_a_clear_error(runs, tmp_path, capsys) -> None:
    broken = tmp_path / "no-model"
    broken.mkdir()
    (broken / "config.json").write_text(json.dumps({"env": {}, "shaping": "none"}))
    with pytest.raises(RunError, match=r"no-model has no model\.zip"):
        load_run(broken)
    assert main(["--rl", str(broken), "--oracle-url", "http://127.0.0.1:9"]) == 2
    assert "no model.zip" in capsys.readouterr().err


def test_unreachable_oracle_names_the_url(capsys) -> None:
    url = f"http://127.0.0.1:{free_port()}"
    with pytest.raises(OracleUnavailable, match=url):
        connect(url, ready_timeout=0.3)
    assert main(["--policies", "llm", "--oracle-url", url, "--oracle-wait", "0.3"]) == 2
    assert url in capsys.readouterr().err


@pytest.mark.slow  # the runs fixture trains DQNs
def test_runs_of_another_env_or_shaping_are_refused(runs, capsys) -> None:
    rl = str(runs["rl"][0])
    assert main(["--env", "roundabout", "--rl", rl, "--oracle-url", "http://127.0.0.1:9"]) == 2
    assert "not --env 'roundabout'" in capsys.readouterr().err
    shaped = str(runs["rl+llm"][0])
    assert main(["--rl", shaped, "--oracle-url", "http://127.0.0.1:9"]) == 2
    assert "shaping 'oracle'" in capsys.readouterr().err


def test_evaluate_checks_its_arguments() -> None:
    client = OracleClient("http://127.0.0.1:9")
    with pytest.raises(ValueError, match="episodes must be >= 1, got 0"):
        evaluate({"llm": OraclePolicy()}, ENV, episodes=0, seed0=0, client=client)
    with pytest.raises(ValueError, match="needs a video_dir"):
        evaluate({"llm": OraclePolicy()}, ENV, episodes=1, seed0=0, client=client, videos=1)


@pytest.mark.slow  # the runs fixture trains DQNs
def test_a_preset_replaces_the_training_setting_and_overrides_apply_on_top(runs) -> None:
    trained = [load_run(path) for path in runs["rl"]]
    assert trained[0].env_config.duration == 5
    config, origin = resolve_env_config(trained, preset="dilu")
    assert config == preset("dilu") and origin == "the dilu preset"
    assert config.env_id == "highway-v0"
    overrides = {"duration": 3, "vehicles_density": 1.5}
    config, origin = resolve_env_config(trained, "highway", True, overrides, preset="dilu")
    assert (config.duration, config.vehicles_density) == (3, 1.5)
    assert (config.ego_spacing, config.lanes_count, config.fast) == (4.0, 4, False)
    assert origin == (
        'the dilu preset, overridden with {"duration": 3, "vehicles_density": 1.5}, '
        "slow (fast=False)"
    )
    assert resolve_env_config([], preset="train")[0] == EnvConfig()


def test_a_preset_of_another_env_or_an_unknown_one_is_refused() -> None:
    roundabout = Run(path=Path("runs/ra"), config={}, env_config=EnvConfig(env="roundabout"))
    with pytest.raises(RunError, match=r"ra was trained on 'roundabout'; the dilu preset is "):
        resolve_env_config([roundabout], preset="dilu")
    with pytest.raises(ValueError, match="--env 'roundabout' contradicts --preset 'dilu'"):
        resolve_env_config([], env="roundabout", preset="dilu")
    with pytest.raises(ValueError, match="unknown env preset 'nope'; known presets: train, dilu"):
        resolve_env_config([], preset="nope")


@pytest.mark.integration
def test_evaluate_on_the_dilu_preset(oracle_server, runs, tmp_path, monkeypatch) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    monkeypatch.chdir(tmp_path)  # the default --out is relative: runs/eval-dilu
    argv = ["--preset", "dilu", "--env-config", '{"duration": 3}', "--rl", str(runs["rl"][0])]
    argv += ["--oracle-url", server.url, "--episodes", "1", "--videos", "0"]
    assert main(argv) == 0
    out = tmp_path / "runs" / "eval-dilu"
    md = (out / "results.md").read_text()
    assert "# Evaluation on highway-v0" in md
    assert 'the dilu preset, overridden with {"duration": 3}' in md
    env_line = next(line for line in md.splitlines() if line.startswith("- env config:"))
    env = json.loads(env_line.split("`")[1])
    assert (env["vehicles_density"], env["ego_spacing"], env["fast"]) == (2.0, 4.0, False)
    episodes = read_csv(out / "episodes.csv")
    assert sorted((row["policy"], row["seed"]) for row in episodes) == [
        ("llm", "1000"),
        ("rl", "1000"),
    ]
    assert all(1 <= int(row["decisions"]) <= 3 for row in episodes)
