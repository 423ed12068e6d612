"""Shaping wrappers, training, resume and the multi-worker launcher, in small real runs."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from gymnasium.utils.env_checker import check_env

from tests.conftest import ROOT
from trainer.checkpoints import latest_checkpoint
from trainer.client import OracleClient
from trainer.envs import EnvConfig, make_env
from trainer.errors import OracleMissed, OracleUnavailable
from trainer.train import TrainConfig, train
from trainer.wrappers import (
    OracleRequestInfo,
    OracleShapedReward,
    OracleShapedVecEnv,
    shape,
    shaped_stats,
)

SHORT = EnvConfig(duration=6)
TINY = {"net_arch": (8,), "learning_starts": 20, "buffer_size": 500, "progress_bar": False}


class RecordingClient:
    """Stands in for OracleClient: answers IDLE, optionally slowly or not at all."""

    def __init__(self, delay: float = 0.0, fail: bool = False) -> None:
        self.delay, self.fail = delay, fail
        self.bodies: list[dict] = []
        self.batches: list[list[dict]] = []
        self.lock = threading.Lock()

    def recommend(self, body):
        with self.lock:
            self.bodies.append(body)
        time.sleep(self.delay)
        if self.fail:
            raise OracleUnavailable("oracle down (test)")
        return {"action": 1, "label": "IDLE", "source": "heuristic"}

    def recommend_batch(self, bodies):
        with self.lock:
            self.batches.append(bodies)
        return [self.recommend(b) for b in bodies]


@pytest.mark.parametrize(
    ("env_reward", "action", "oracle", "expected"),
    [
        (1.0, 1, 1, (0.7 * 1.0 + 0.3, 1.0)),
        (1.0, 3, 1, (0.7, 0.0)),
        (0.5, 4, 4, (0.35 + 0.3, 1.0)),
        (0.0, 0, 2, (0.0, 0.0)),
        (0.8, 2, None, (0.8, 0.0)),  # no recommendation: the env reward alone
    ],
)
def test_shaped_reward_arithmetic(env_reward, action, oracle, expected):
    rec = None if oracle is None else {"action": oracle}
    value, llm = shape(env_reward, np.int64(action), rec)
    assert (value, llm) == pytest.approx(expected)
    assert shape(1.0, 1, {"action": 1}, env_weight=0.5, llm_weight=0.5) == (1.0, 1.0)


def test_recommendation_is_prefetched_when_the_state_exists():
    client = RecordingClient(delay=0.05)
    env = OracleShapedReward(make_env(SHORT), client)
    env.reset(seed=0)
    time.sleep(0.02)
    assert len(client.bodies) == 1  # asked before the agent acted
    assert client.bodies[0]["env"] == "highway" and "last_action" not in client.bodies[0]
    _, reward, _, _, info = env.step(1)
    assert info["oracle_source"] == "heuristic" and info["llm_reward"] == 1.0
    assert reward == pytest.approx(0.7 * info["env_reward"] + 0.3)
    time.sleep(0.02)
    assert len(client.bodies) == 2 and client.bodies[1]["last_action"] == "IDLE"
    env.close()


def test_a_down_or_slow_oracle_leaves_the_env_reward(caplog):
    for client, timeout in ((RecordingClient(fail=True), 1.0), (RecordingClient(delay=0.5), 0.05)):
        env = OracleShapedReward(make_env(SHORT), client, timeout=timeout)
        env.reset(seed=1)
        _, reward, _, _, info = env.step(4)
        assert info["oracle_source"] == "miss" and reward == info["env_reward"]
        assert shaped_stats(env)["oracle_missed"] == 1
        env.close()
    assert "oracle missed" in caplog.text

    strict = OracleShapedReward(make_env(SHORT), RecordingClient(fail=True), required=True)
    strict.reset(seed=1)
    with pytest.raises(OracleMissed, match="oracle down"):
        strict.step(1)
    strict.close()


def test_wrapper_passes_gymnasium_check_env(oracle_server):
    server = oracle_server(ORACLE_CHAIN="heuristic")  # no cache: info is the same on a rerun
    client = OracleClient(server.url)
    env = OracleShapedReward(make_env(SHORT), client)
    check_env(env, skip_render_check=True, skip_close_check=True)
    env.close()
    client.close()


def test_vectorized_shaping_makes_one_batch_call_per_step():
    from stable_baselines3.common.vec_env import DummyVecEnv

    client = RecordingClient()
    venv = OracleShapedVecEnv(
        DummyVecEnv([lambda: OracleRequestInfo(make_env(EnvConfig(duration=3)))] * 2), client
    )
    venv.reset()
    dones_seen = 0
    for _ in range(7):
        _, rewards, dones, infos = venv.step(np.array([1, 3]))
        dones_seen += int(dones.sum())
        assert infos[0]["llm_reward"] == 1.0 and infos[1]["llm_reward"] == 0.0
        assert rewards[0] == pytest.approx(0.7 * infos[0]["env_reward"] + 0.3)
        assert rewards[1] == pytest.approx(0.7 * infos[1]["env_reward"])
    assert dones_seen >= 2  # episodes ended and were reset under the wrapper
    # The reset's request went out at once, each step's with the next actions: the state after
    # the last step is asked about when its actions are sent, before that step is waited for.
    time.sleep(0.05)
    assert len(client.batches) == 7
    venv.step_async(np.array([1, 3]))
    for _ in range(100):  # the 8th request is in flight
        if len(client.batches) == 8:
            break
        time.sleep(0.01)
    assert len(client.batches) == 8 and all(len(b) == 2 for b in client.batches)
    venv.step_wait()
    # After an automatic reset, the next request is for the new episode's first state.
    assert any("last_action" not in b[0] for b in client.batches[1:])
    venv.close()


@pytest.mark.parametrize("vectorized", [False, True])
def test_both_wrappers_miss_and_require_alike(vectorized, caplog):
    """One collect path: a down oracle is a counted miss, or OracleMissed when required."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    def build(client, required):
        if vectorized:
            venv = DummyVecEnv([lambda: OracleRequestInfo(make_env(SHORT))])
            return OracleShapedVecEnv(venv, client, required=required)
        return OracleShapedReward(make_env(SHORT), client, required=required)

    def step(env, action):
        if vectorized:
            _, rewards, _, infos = env.step(np.array([action]))
            return rewards[0], infos[0]
        _, reward, _, _, info = env.step(action)
        return reward, info

    lenient = build(RecordingClient(fail=True), required=False)
    lenient.reset()
    reward, info = step(lenient, 1)
    assert info["oracle_source"] == "miss" and reward == pytest.approx(info["env_reward"])
    assert shaped_stats(lenient) == {
        "oracle_asked": 0,
        "oracle_missed": 1,
        "oracle_matched": 0,
        "oracle_agreement": 0.0,
        "oracle_wait_s": pytest.approx(shaped_stats(lenient)["oracle_wait_s"]),
        "oracle_sources": {},  # a miss has no source
        "oracle_deferred": 0,
    }
    lenient.close()
    assert "oracle down (test)" in caplog.text
    strict = build(RecordingClient(fail=True), required=True)
    strict.reset()
    with pytest.raises(OracleMissed, match="oracle down"):
        step(strict, 1)
    strict.close()


def test_vectorized_shaping_without_request_info_is_a_miss_or_an_error():
    """Sub-envs without OracleRequestInfo: each step is a miss saying so; required raises."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = OracleShapedVecEnv(DummyVecEnv([lambda: make_env(SHORT)]), RecordingClient())
    venv.reset()
    _, _, _, infos = venv.step(np.array([1]))
    assert infos[0]["oracle_source"] == "miss" and shaped_stats(venv)["oracle_missed"] == 1
    venv.close()
    strict = OracleShapedVecEnv(
        DummyVecEnv([lambda: make_env(SHORT)]), RecordingClient(), required=True
    )
    strict.reset()
    with pytest.raises(OracleMissed, match="wrap it in OracleRequestInfo"):
        strict.step(np.array([1]))
    strict.close()


@pytest.mark.integration
def test_train_shaped_and_resume(tmp_path, oracle_server):
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    config = TrainConfig(
        env=SHORT,
        shaping="oracle",
        timesteps=120,
        checkpoint_every=60,
        out=tmp_path / "run",
        oracle_url=server.url,
        **TINY,
    )
    model = train(config)
    assert model.exists()
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["shaping"] == "oracle" and saved["learning_rate"] == 5e-4
    assert saved["exploration_fraction"] == 0.7 and saved["gamma"] == 0.8
    progress = json.loads((tmp_path / "run" / "progress.json").read_text())
    assert progress["timesteps"] == 120 and progress["oracle_asked"] == 120
    assert progress["oracle_missed"] == 0
    monitor = list((tmp_path / "run" / "monitor").glob("*.monitor.csv"))
    assert monitor and len(monitor[0].read_text().splitlines()) > 2
    checkpoint = latest_checkpoint(tmp_path / "run")
    assert checkpoint is not None and checkpoint[0].name == "dqn_120_steps.zip"
    assert checkpoint[1] is not None  # the newest replay buffer is kept
    assert len(list((tmp_path / "run" / "checkpoints").glob("dqn_replay_buffer_*.pkl"))) == 1
    assert len(list((tmp_path / "run" / "checkpoints").glob("rng_*.pkl"))) == 1

    longer = TrainConfig(**{**config.__dict__, "timesteps": 180})
    train(longer, resume=True)
    from stable_baselines3 import DQN

    assert DQN.load(tmp_path / "run" / "model.zip", device="cpu").num_timesteps == 180


@pytest.mark.slow  # SB3's subprocess envs
@pytest.mark.integration
def test_training_survives_an_oracle_that_is_down(tmp_path):
    config = TrainConfig(
        env=SHORT,
        shaping="oracle",
        timesteps=40,
        out=tmp_path / "run",
        oracle_url="http://127.0.0.1:9",  # nothing listens there
        oracle_timeout=0.1,
        oracle_wait=0.5,
        **TINY,
    )
    train(config)
    progress = json.loads((tmp_path / "run" / "progress.json").read_text())
    assert progress["oracle_missed"] >= 40 and progress["oracle_asked"] == 0


def _launch(tmp_path, server, timesteps):
    return subprocess.Popen(
        [
            sys.executable, "-m", "trainer.launch", "--workers", "2",
            "--oracle-url", server.url, "--out", str(tmp_path / "sweep"), "--refresh", "0.5",
            "--prompts", "full,minimal", "--",
            "--shaping", "oracle", "--timesteps", str(timesteps), "--duration", "6",
            "--net-arch", "8", "--learning-starts", "20", "--buffer-size", "500",
        ],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip


@pytest.mark.integration
def test_launch_two_workers_on_one_oracle(tmp_path, oracle_server):
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    proc = _launch(tmp_path, server, 60)
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, out[-2000:]
    assert "2/2 worker(s) finished" in out
    for i, prompt in enumerate(["full", "minimal"]):
        run = tmp_path / "sweep" / f"worker-{i}"
        assert (run / "model.zip").exists()
        config = json.loads((run / "config.json").read_text())
        assert (config["seed"], config["prompt"]) == (i, prompt)


@pytest.mark.integration
def test_launch_stops_cleanly_on_ctrl_c(tmp_path, oracle_server):
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    proc = _launch(tmp_path, server, 100_000)
    deadline = time.monotonic() + 120

    def steps(i):
        try:
            return json.loads((tmp_path / "sweep" / f"worker-{i}" / "progress.json").read_text())[
                "timesteps"
            ]
        except (OSError, ValueError):
            return 0

    while min(steps(0), steps(1)) < 10:  # both are training
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out[-2000:]
    for i in range(2):  # each worker saved its model on the way out
        assert (tmp_path / "sweep" / f"worker-{i}" / "model.zip").exists()


def test_deferred_answers_are_counted_and_kept_across_a_resume():
    class Deferring(RecordingClient):
        def recommend(self, body):
            return {**super().recommend(body), "deferred": True}

    env = OracleShapedReward(make_env(SHORT), Deferring())
    env.reset()
    for _ in range(3):
        env.step(1)
    stats = shaped_stats(env)
    assert stats["oracle_deferred"] == 3 and stats["oracle_sources"] == {"heuristic": 3}
    env.close()
    again = OracleShapedReward(make_env(SHORT), RecordingClient())
    again.oracle.restore(stats)
    again.reset()
    again.step(1)
    assert shaped_stats(again)["oracle_deferred"] == 3
    again.close()
