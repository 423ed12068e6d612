"""The teaching methods' parts (trainer.teaching), on their own and in tiny real trainings."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import DummyVecEnv

from oracle_service.contract.schemas import ACTION_NAMES
from trainer.config import TrainConfig
from trainer.envs import EnvConfig, make_env
from trainer.teaching.buffer import TeacherReplayBuffer
from trainer.teaching.dqn import Losses, TeachingDQN
from trainer.teaching.guide import Guide
from trainer.teaching.rewards import LookBackAdvice, Match, PlaceboTeacher
from trainer.teaching.schedule import decayed
from trainer.teaching.shield import SAFEST_FIRST, shielded, unsafe_actions

SHORT = EnvConfig(duration=6)
A = {name: i for i, name in enumerate(ACTION_NAMES)}


def test_schedule_decays_linearly_to_zero_at_its_fraction():
    assert decayed(10, 0.0, 0.5) == 10
    assert decayed(10, 0.25, 0.5) == pytest.approx(5)
    assert decayed(10, 0.5, 0.5) == 0 and decayed(10, 0.9, 0.5) == 0
    with pytest.raises(ValueError, match="fraction"):
        decayed(1, 0.1, 0.0)


def test_match_is_the_thesis_term():
    term = Match(0.7, 0.3)
    assert term(0, 1.0, 2, {"action": 2}) == pytest.approx((1.0, 1.0))
    assert term(0, 1.0, 1, {"action": 2}) == pytest.approx((0.7, 0.0))
    assert term(0, 0.5, 1, None) == (0.5, 0.0)  # no answer: the env reward alone


@pytest.mark.parametrize("terminated", [True, False])
def test_look_back_advice_telescopes_so_the_return_of_an_action_does_not_depend_on_it(terminated):
    """sum_k gamma^k F_{t+k} over the rest of an episode = -Phi(s_{t-1}, a_{t-1}) / gamma
    (+ gamma^(T-1-t) Phi_{T-1} when a time limit, not a termination, ends it)."""
    gamma, rng = 0.8, np.random.default_rng(0)
    phis = rng.integers(0, 2, size=12)
    term = LookBackAdvice(env_weight=1.0, llm_weight=1.0, gamma=gamma, n_envs=1)
    shaping = []
    for t, phi in enumerate(phis):
        last = t == len(phis) - 1
        reward, matched = term(0, 0.0, 1, {"action": 1 if phi else 0}, terminated and last, last)
        shaping.append(reward)
        assert matched == phi
    for t in range(len(phis)):
        tail = sum(gamma**k * f for k, f in enumerate(shaping[t:]))
        expected = -(phis[t - 1] / gamma if t > 0 else 0.0)
        if not terminated:
            expected += gamma ** (len(phis) - 1 - t) * phis[-1]
        assert tail == pytest.approx(expected)
    assert term.previous[0] == 0  # the next episode starts afresh


def test_placebo_teacher_is_seeded_uniform_and_continues_after_a_restore():
    teacher = PlaceboTeacher(seed=3)
    draws = [a["action"] for _ in range(400) for a in teacher.recommend_batch([{}, {}])]
    counts = np.bincount(draws, minlength=5)
    assert counts.min() > 120 and counts.max() < 200  # 800 draws, 160 expected each
    again = PlaceboTeacher(seed=3)
    again.restore({"placebo_calls": 200})
    assert [a["action"] for a in again.recommend_batch([{}, {}])] == draws[400:402]
    assert PlaceboTeacher(seed=4).recommend_batch([{}] * 20) != PlaceboTeacher(3).recommend_batch(
        [{}] * 20
    )


def test_the_shield_replaces_an_unsafe_action_by_the_recommendation_or_the_safest():
    answer = {"action": A["IDLE"], "unsafe": ["FASTER", "LANE_LEFT"]}
    assert unsafe_actions(answer) == {A["FASTER"], A["LANE_LEFT"]}
    assert shielded(A["SLOWER"], answer) == A["SLOWER"]  # not marked: let through
    assert shielded(A["FASTER"], answer) == A["IDLE"]  # marked: the recommendation
    both = {"action": A["FASTER"], "unsafe": ["FASTER", "SLOWER"]}
    assert shielded(A["FASTER"], both) == A["IDLE"]  # the recommendation is marked too
    assert SAFEST_FIRST[0] == A["SLOWER"]
    assert shielded(A["FASTER"], None) == A["FASTER"]  # no answer: no shield
    assert shielded(A["FASTER"], {"action": 1}) == A["FASTER"]  # an answer without the field
    with pytest.raises(ValueError, match="BRAKE"):
        unsafe_actions({"action": 1, "unsafe": ["BRAKE"]})


def test_the_guide_drives_the_first_decisions_on_a_shrinking_schedule_and_shields():
    guide = Guide(2, jump_start=3, total_steps=4000, fraction=0.5, shield=True)
    answers = [{"action": A["IDLE"], "unsafe": ["FASTER"]}, None]
    agent = np.array([A["FASTER"], A["FASTER"]])
    assert guide.horizon() == 3
    executed = guide.act(agent, answers)
    # env 0: guided (IDLE); env 1 has no answer: the agent's action goes, unshielded
    assert list(executed) == [A["IDLE"], A["FASTER"]]
    guide.stepped(np.array([False, False]))
    for _ in range(2):
        guide.act(agent, answers)
        guide.stepped(np.array([False, False]))
    assert guide.guided == 3
    # past the horizon the agent drives, and the shield replaces its unsafe FASTER
    assert guide.act(agent, [{"action": A["SLOWER"], "unsafe": ["FASTER"]}, None])[0] == A["SLOWER"]
    assert guide.shielded == 1 and guide.guided == 3
    guide.steps = 1000  # a quarter of the run: half the horizon
    assert guide.horizon() == 2
    guide.steps = 2000  # half the run: the horizon has shrunk to 0
    assert guide.horizon() == 0
    again = Guide(2, jump_start=3, total_steps=4000)
    again.restore(guide.stats())
    assert again.steps == 2000 and again.guided == 3 and again.shielded == 1


def _buffer(size: int = 64, n_envs: int = 1) -> TeacherReplayBuffer:
    env = make_env(SHORT)
    try:
        return TeacherReplayBuffer(size, env.observation_space, env.action_space, n_envs=n_envs)
    finally:
        env.close()


def test_the_buffer_keeps_teacher_actions_and_draws_its_demonstration_share():
    buffer = _buffer()
    obs = np.zeros((1, 10, 5), dtype=np.float32)
    for k in range(10):
        info = {"oracle_action": None if k % 2 else 3}
        buffer.add(obs + k, obs + k + 1, np.array([1]), np.array([0.5]), np.array([0.0]), [info])
    demos = np.ones((6, 10, 5), dtype=np.float32) * 100
    buffer.add_demonstrations(demos, np.full(6, 4), np.ones(6), demos, np.zeros(6))
    buffer.demo_share = 0.25
    batch = buffer.sample(32)
    assert int(batch.demo.sum()) == 8  # round(0.25 * 32)
    assert (batch.actions[batch.demo] == 4).all() and (batch.teacher_actions[batch.demo] == 4).all()
    agent = ~batch.demo
    taught = batch.teacher_actions[agent]
    assert set(taught.tolist()) <= {-1, 3} and (batch.actions[agent] == 1).all()
    restored = pickle.loads(pickle.dumps(buffer))  # what a checkpoint keeps
    assert restored.demonstrations == 6 and (restored.teacher_actions[:10, 0] >= -1).all()
    with pytest.raises(ValueError, match="rewards"):
        buffer.add_demonstrations(demos, np.full(6, 4), np.ones(5), demos, np.zeros(6))


def _taught_model(losses: Losses) -> TeachingDQN:
    venv = DummyVecEnv([lambda: make_env(SHORT)])
    model = TeachingDQN(
        "MlpPolicy", venv, learning_rate=1e-3, buffer_size=200, learning_starts=0, batch_size=32,
        policy_kwargs={"net_arch": [32]}, replay_buffer_class=TeacherReplayBuffer, seed=0,
        device="cpu", target_update_interval=20,
    )  # fmt: skip
    model.losses = losses
    model._current_progress_remaining = 1.0
    from stable_baselines3.common.logger import Logger

    # configure(None, []) would make an empty SB3-* dir in /tmp: a logger with no folder.
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def test_pretraining_with_the_margin_loss_teaches_the_demonstrated_actions():
    model = _taught_model(Losses(demo_share=0.25, demo_margin=0.8))
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(64, 10, 5)).astype(np.float32)
    expert = np.where(obs[:, 1, 1] > 0, A["LANE_LEFT"], A["SLOWER"])  # a rule of the state
    model.replay_buffer.add_demonstrations(obs, expert, np.zeros(64), obs, np.ones(64))
    before = (model.predict(obs, deterministic=True)[0] == expert).mean()
    model.pretrain(300, 32)
    after = (model.predict(obs, deterministic=True)[0] == expert).mean()
    assert after >= 0.9 and after > before


def test_the_distillation_loss_pulls_the_greedy_action_toward_the_teacher():
    model = _taught_model(Losses(distill_weight=5.0, distill_temperature=1.0, fraction=1.0))
    rng = np.random.default_rng(2)
    buffer = model.replay_buffer
    teacher = []
    for _ in range(150):
        o = rng.normal(size=(1, 10, 5)).astype(np.float32)
        a = A["FASTER"] if o[0, 1, 2] > 0 else A["IDLE"]
        teacher.append((o[0], a))
        action = np.array([rng.integers(0, 5)])
        buffer.add(o, o, action, np.zeros(1), np.ones(1), [{"oracle_action": a}])
    obs = np.stack([o for o, _ in teacher])
    wanted = np.array([a for _, a in teacher])
    model._gradient_steps(300, 32)
    assert (model.predict(obs, deterministic=True)[0] == wanted).mean() >= 0.85


def test_the_buffer_stores_the_action_executed_not_the_one_chosen():
    model = _taught_model(Losses())
    obs = np.zeros((1, 10, 5), dtype=np.float32)
    model._last_obs = obs
    model._store_transition(
        model.replay_buffer, np.array([A["FASTER"]]), obs, np.zeros(1), np.zeros(1),
        [{"executed_action": A["SLOWER"], "oracle_action": A["SLOWER"]}],
    )  # fmt: skip
    assert model.replay_buffer.actions[0, 0, 0] == A["SLOWER"]
    assert model.replay_buffer.teacher_actions[0, 0] == A["SLOWER"]


def test_config_names_the_method_and_refuses_a_placebo_with_the_oracles_aids():
    assert TrainConfig().method == "rl"
    assert TrainConfig(shaping="match").shaping == "oracle"
    assert TrainConfig(shaping="match").method == "rl+llm"
    config = TrainConfig(shaping="advice", demonstrations=10, distill_weight=1, shield=True)
    assert config.method == "rl+advice+dqfd+distill+shield" and config.asks_oracle
    assert TrainConfig(shaping="placebo").asks_oracle is False
    assert TrainConfig(shaping="placebo").shaped
    assert TrainConfig(jump_start=5, arm="rl+mine").label == "rl+mine"
    with pytest.raises(ValueError, match="shaping must be one of"):
        TrainConfig(shaping="imitate")
    for bad in ({"demo_share": 1.0}, {"teach_fraction": 0.0}, {"jump_start": -1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrainConfig(**bad)
    with pytest.raises(ValueError, match="placebo"):
        TrainConfig(shaping="placebo", shield=True)


@pytest.mark.slow  # trains, stops and resumes a run
def test_a_resumed_run_continues_its_envs_random_stream(tmp_path, monkeypatch):
    """Today's fix: a resume used to re-seed the envs with the run's seed, replaying its first
    episodes (the cache hits of the thesis study's resumed rl+llm runs showed it)."""
    from trainer import envs
    from trainer.train import train

    starts: list[np.ndarray] = []
    reset = envs.ThesisKnobs.reset

    def recording(self, **kwargs):
        obs, info = reset(self, **kwargs)
        starts.append(np.array(obs))
        return obs, info

    monkeypatch.setattr(envs.ThesisKnobs, "reset", recording)
    config = TrainConfig(
        env=SHORT, timesteps=60, checkpoint_every=30, out=tmp_path / "run", overlap=False,
        net_arch=(8,), learning_starts=20, buffer_size=500, progress_bar=False,
    )  # fmt: skip
    train(config)
    first = starts[1]  # starts[0]: the probe SB3 makes of the env's spaces
    before = len(starts)
    train(TrainConfig(**{**config.__dict__, "timesteps": 90}), resume=True)
    resumed = starts[before:]
    assert resumed, "the resumed run reset no env"
    assert not any(np.array_equal(first, s) for s in resumed[:2]), "the first episode replayed"
