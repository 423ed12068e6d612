"""The ``[choice]`` lists of a study file (``among``, ``also_test``, ``confirm_seeds``): a bad
entry of any kind is a StudyError naming its key, and the two lists of arms are held to the same
rules, said the same way (trainer.study.choice._screened_arms)."""

from __future__ import annotations

from pathlib import Path

import pytest

from trainer.study.spec import StudyError, load

SMOKE = Path(__file__).resolve().parents[2] / "studies" / "smoke.toml"
CHOICE = [
    "arms=['rl+llm', 'rl+placebo', 'rl+jsrl']",
    "env.highway.seeds=[0, 1]",
    "env.highway.evaluate={train = 3, dilu = 2}",
    "choice.episodes=2",
    "choice.seed0=1300000",
    "choice.confirm_seeds=[2]",
]


@pytest.mark.parametrize("key", ["among", "also_test"])
@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("[{arm = 'rl+llm'}]", r"{key} must be a list of distinct arms, got \[\{'arm'"),
        ("[['rl+llm']]", r"{key} must be a list of distinct arms, got \[\['rl\+llm'\]\]"),
        ("[1]", r"{key} must be a list of distinct arms, got \[1\]"),
        ("['rl+jsrl', 'rl+jsrl']", "{key} must be a list of distinct arms"),
        ("'rl+llm'", "{key} must be a list of distinct arms, got 'rl\\+llm'"),
        ("['rl', 'dqn']", r"{key} \['rl', 'dqn'\]: not arms of the study"),
    ],
)
def test_both_lists_of_arms_refuse_a_bad_entry_naming_their_key(key, value, message):
    with pytest.raises(StudyError, match=r"\[choice\] " + message.replace("{key}", key)):
        load(SMOKE, [*CHOICE, f"choice.{key}={value}"])


@pytest.mark.parametrize("value", ["[{seed = 3}]", "[[3]]", "[3, 3]", "[]", "3"])
def test_confirm_seeds_refuse_a_bad_entry_naming_the_key(value):
    with pytest.raises(StudyError, match=r"\[choice\] confirm_seeds must be"):
        load(SMOKE, [*CHOICE, f"choice.confirm_seeds={value}"])


def test_the_lists_come_back_in_the_studys_arms_order():
    spec = load(
        SMOKE, [*CHOICE, "choice.among=['rl+jsrl', 'rl+llm']", "choice.also_test=['rl+placebo']"]
    ).choice
    assert spec is not None
    assert (spec.among, spec.also_test) == (("rl+llm", "rl+jsrl"), ("rl+placebo",))
