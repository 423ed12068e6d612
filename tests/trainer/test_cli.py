"""The trainer's command lines, derived from their dataclasses, parse as they did before.

``data/cli_examples.json`` holds command lines (those of the README of the time, docker-compose.yml,
trainer/demo.py and trainer/launch.py, and every documented flag) with the config that the
hand-written parsers gave for each, recorded before the CLIs were derived from the dataclasses.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from docs_gen.commands import documents, shown_command_lines
from trainer import evaluate, train

EXAMPLES = json.loads((Path(__file__).parent / "data" / "cli_examples.json").read_text())


def _plain(value: object) -> object:
    return json.loads(json.dumps(value, default=str))


@pytest.fixture(autouse=True)
def _no_oracle_environment(monkeypatch):
    monkeypatch.delenv("ORACLE_URL", raising=False)
    monkeypatch.delenv("ORACLE_API_KEY", raising=False)


@pytest.mark.parametrize("example", EXAMPLES["train"], ids=lambda e: " ".join(e["argv"]) or "-")
def test_train_command_lines_parse_as_before(example):
    config, resume = train.parse_args(example["argv"])
    assert _plain(config.to_dict()) == example["config"]
    assert resume == example["resume"]


@pytest.mark.parametrize("example", EXAMPLES["evaluate"], ids=lambda e: " ".join(e["argv"]) or "-")
def test_evaluate_command_lines_parse_as_before(example):
    options = evaluate.parse_args(example["argv"])
    assert _plain(dataclasses.asdict(options)) == example["options"]


def test_every_documented_trainer_command_makes_a_valid_config():
    """The trainer commands of the README and the docs (docs_gen.commands.documents) build
    their config: the parser takes them and the config's own checks pass."""
    found = 0
    for doc in documents():
        for line in shown_command_lines(doc.read_text()):
            if line.mention or line.module not in ("trainer.train", "trainer.evaluate"):
                continue
            try:
                if line.module == "trainer.train":
                    train.parse_args(line.words)
                else:
                    evaluate.parse_args(line.words)
            except (SystemExit, ValueError) as exc:
                raise AssertionError(f"{doc.name}: {line.module} {line.words}: {exc}") from exc
            found += 1
    assert found >= 8


def test_the_environment_gives_the_oracle_defaults(monkeypatch):
    monkeypatch.setenv("ORACLE_URL", "http://oracle:8000")
    monkeypatch.setenv("ORACLE_API_KEY", "k")
    config, _ = train.parse_args([])
    assert (config.oracle_url, config.oracle_api_key) == ("http://oracle:8000", "k")
    assert config.to_dict()["oracle_api_key"] == "***"
    options = evaluate.parse_args([])
    assert (options.oracle_url, options.api_key) == ("http://oracle:8000", "k")


def test_random_seed_is_drawn_and_recorded():
    seeds = {train.parse_args(["--seed", "random"])[0].seed for _ in range(5)}
    assert all(isinstance(s, int) and 0 <= s < 2**31 for s in seeds) and len(seeds) > 1
    config, _ = train.parse_args(["--seed", "random"])
    assert config.to_dict()["seed"] == config.seed
    assert config.to_dict()["out"] == f"runs/highway-none-s{config.seed}"


def test_help_documents_every_train_field(capsys):
    with pytest.raises(SystemExit):
        train.parse_args(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for documented in (
        "--net-arch NET_ARCH hidden layer sizes, comma separated (default: 256,256)",
        "--density DENSITY highway-env's traffic density: N, or LOW:HIGH drawn per episode",
        "--initial-lane INITIAL_LANE the ego's first lane: N, LOW:HIGH, or random",
        "--progress, --no-progress a progress bar (default: on)",
        "--slow, --no-slow highway-v0",
        "--oracle-url ORACLE_URL the oracle's URL, or several: a,b,c (default: $ORACLE_URL,",
        "--out OUT run directory (default: runs/<env>-<shaping>-s<seed>)",
        "--gamma GAMMA discount factor (default: 0.8)",
        "--resume",
    ):
        assert documented in text
    assert "--oracle-api-key" not in text  # a secret: from $ORACLE_API_KEY only


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--episodes", "0"], "--episodes must be >= 1, got 0"),
        (["--videos", "-1"], "--videos must be >= 0, got -1"),
        (["--env-config", "[1]"], "--env-config must be a JSON object"),
        (["--policies", "rl,nope"], "choose from rl,llm,rl+llm"),
        (["--policies", "rl"], "policy rl needs --rl RUN"),
        (["--prompt", "chatty"], "invalid choice: 'chatty'"),
        (["--preset", "nope"], "unknown env preset 'nope'; known presets: train, dilu"),
        (["--oracle-url", "http://a:1,"], "oracle URL 2 of 2 in 'http://a:1,' is empty"),
    ],
)
def test_bad_evaluate_options_exit_2_with_the_reason(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        evaluate.parse_args(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_train_main_refuses_a_bad_value_with_exit_2(capsys):
    assert train.main(["--timesteps", "0"]) == 2
    assert "timesteps must be >= 1, got 0" in capsys.readouterr().err


def test_highway_knobs_on_the_roundabout_are_refused(capsys):
    """They used to be dropped silently; now the config says they do not apply."""
    assert train.main(["--env", "roundabout", "--density", "1.5"]) == 2
    assert "vehicles_density apply to the highway, not the roundabout" in capsys.readouterr().err
