"""The arm registry (``trainer.arms``): every arm a valid run, a study file's own arms, and the
arm a run's config.json names."""

from __future__ import annotations

import pytest

from trainer import arms
from trainer.arms import ARMS, Arm, define, policy_of
from trainer.config import TrainConfig


@pytest.mark.parametrize("name", list(ARMS))
def test_every_registered_arm_is_a_valid_run(name):
    arm = ARMS[name]
    config = arm.config(timesteps=100, seed=3)
    assert isinstance(config, TrainConfig) and config.timesteps == 100
    # An arm asks an oracle in training exactly when its config does.
    assert arm.asks_oracle == config.asks_oracle
    # Its name is its method, but for the arms that differ in their oracle, not their training.
    expected = "rl+llm" if name in ("rl+surrogate", "rl+async") else name
    assert config.method == expected
    assert arm.teacher("heuristic", "heuristic") == (
        None
        if not arm.asks_oracle
        else f"heuristic via {arm.chain_for('heuristic')}"
        + (" (async mode)" if arm.asynchronous else "")
    )


def test_the_registered_arms_and_their_defaults():
    assert list(ARMS)[:4] == ["rl", "rl+llm", "rl+surrogate", "rl+async"]
    assert arms.DEFAULT_ARMS == ("rl", "rl+llm", "rl+surrogate")
    assert ARMS["rl+jsrl"].config().jump_start == arms.JUMP_START == 20
    assert ARMS["rl+dqfd"].config().demonstrations == arms.DEMONSTRATIONS == 2000
    assert ARMS["rl+distill"].config().distill_weight == arms.DISTILL_WEIGHT == 1.0
    assert ARMS["rl+shield"].config().shield and ARMS["rl+placebo"].chain is None
    assert ARMS["rl+surrogate"].surrogate and not ARMS["rl+llm"].surrogate
    assert ARMS["rl+async"].chain_for("claude") == "cache,surrogate,claude,heuristic"
    assert ARMS["rl+async"].oracle == {"ORACLE_CHAIN_MODE": "async"}
    assert ARMS["rl+llm"].teacher("fake:assertive", "claude") == "fake:assertive via cache,claude"


def test_an_unknown_arm_is_refused_naming_the_known_ones():
    with pytest.raises(
        ValueError, match=r"unknown arm 'ppo'; known arms: rl, rl\+llm, .*rl\+shield"
    ):
        arms.get("ppo")


def test_a_combination_is_defined_by_its_options_alone():
    table = {"train": {"shaping": "oracle", "demonstrations": 2000, "shield": True}}
    arm = define("rl+llm+dqfd+shield", table)
    assert arm.chain == "cache,{teacher}" and arm.compare == ("rl+llm", "rl")
    assert arm.config().method == "rl+llm+dqfd+shield"
    jsrl_dqfd = define("rl+jsrl+dqfd", {"train": {"jump_start": 5, "demonstrations": 100}})
    assert jsrl_dqfd.asks_oracle and jsrl_dqfd.config().method == "rl+jsrl+dqfd"
    own = define("rl+placebo2", {"train": {"shaping": "placebo"}, "compare": ["rl+placebo"]})
    assert own.chain is None and own.compare == ("rl+placebo",)


def test_a_registered_arms_default_is_tuned_but_its_method_kept():
    changed = ARMS["rl+jsrl"].changed({"train": {"jump_start": 5, "teach_fraction": 0.3}})
    assert (changed.config().jump_start, changed.config().teach_fraction) == (5, 0.3)
    assert changed.chain == ARMS["rl+jsrl"].chain and changed.color == ARMS["rl+jsrl"].color
    with pytest.raises(ValueError, match=r"method rl\+llm\+jsrl, not rl\+jsrl"):
        ARMS["rl+jsrl"].changed({"train": {"shaping": "oracle"}})
    with pytest.raises(ValueError, match="the oracle of rl\\+async is its driver's"):
        ARMS["rl+async"].changed({"chain": "cache,{teacher}"})


@pytest.mark.parametrize(
    ("name", "table", "message"),
    [
        (
            "rl+x",
            {"train": {"shaping": "oracle"}, "colour": "red"},
            r"unknown key\(s\) \['colour'\]",
        ),
        ("rl+x", {"train": {"jump_strat": 3}}, r"jump_strat"),
        (
            "rl+x",
            {"train": {"seed": 3, "shield": True}},
            r"sets \['seed'\], not TrainConfig fields",
        ),
        ("rl+x", {"train": {"jump_start": -1}}, r"jump_start must be >= 0, got -1"),
        ("rl+x", {"train": {"shield": True}, "chain": "cache,gpt"}, r"unknown link\(s\) \['gpt'\]"),
        ("rl+x", {"train": {"shaping": "placebo"}, "chain": "cache,{teacher}"}, "asks no oracle"),
        ("rl+x", {"learning_rate": 0.1}, r"unknown key\(s\) \['learning_rate'\]"),
        ("rl+x", {"chain": "cache,{teacher}"}, "train options that make its method"),
        ("llm", {"train": {"shield": True}}, "not 'llm'"),
        ("RL X", {"train": {"shield": True}}, "lower-case letters"),
        ("rl+x", {"train": {"shield": True}, "oracle": {"CHAIN": "x"}}, "ORACLE_"),
        ("rl+x", {"train": "shield"}, "train must be a mapping"),
    ],
)
def test_a_bad_definition_says_what_is_wrong(name, table, message):
    with pytest.raises(ValueError, match=message):
        define(name, table)


def test_a_runs_arm_is_read_from_its_config_json():
    assert policy_of({"arm": "rl+llm/minimal", "method": "rl+llm", "shaping": "oracle"}) == (
        "rl+llm/minimal"
    )
    assert policy_of({"arm": None, "method": "rl+dqfd", "shaping": "none"}) == "rl+dqfd"
    # Written before config.json named the arm or the method: by the shaping.
    assert policy_of({"shaping": "none"}) == "rl" and policy_of({"shaping": "oracle"}) == "rl+llm"
    assert policy_of({}) == "rl"
    with pytest.raises(ValueError, match="unknown shaping 'fancy'"):
        policy_of({"shaping": "fancy"})


def test_an_arm_is_a_frozen_value():
    arm = Arm("rl+mine", {"shield": True}, "cache,{teacher}")
    with pytest.raises(AttributeError):
        arm.name = "other"  # type: ignore[misc]
    assert hash(arm) == hash(Arm("rl+mine", {"shield": True}, "cache,{teacher}"))
