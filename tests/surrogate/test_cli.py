"""The surrogate's command lines, derived from their dataclasses, parse as they did before.

``data/cli_examples.json`` holds command lines (those of README.md, BENCHMARKS.md,
docker-compose.yml, trainer/demo.py and the benchmarks, and every flag) with the settings that
the hand-written parsers gave for each, and their ``--help``, recorded before the CLIs were
derived from the dataclasses.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from pathlib import Path

import pytest

from docs_gen.commands import documents, shown_command_lines
from surrogate import dataset, fit, refit

EXAMPLES = json.loads((Path(__file__).parent / "data" / "cli_examples.json").read_text())


def _plain(value: object) -> object:
    return json.loads(json.dumps(value, default=str))


def _ids(example: dict) -> str:
    return " ".join(example["argv"]) or "-"


@pytest.fixture(autouse=True)
def _no_oracle_environment(monkeypatch):
    monkeypatch.delenv("ORACLE_API_KEY", raising=False)
    monkeypatch.delenv("ORACLE_ADMIN_KEY", raising=False)


@pytest.mark.parametrize("example", EXAMPLES["dataset"], ids=_ids)
def test_dataset_command_lines_parse_as_before(example):
    config, options = dataset.parse_args(example["argv"])
    expected = dict(example["options"])
    if expected["workers"] == "os.cpu_count()":
        expected["workers"] = os.cpu_count() or 1
    assert _plain(dataclasses.asdict(config)) == example["config"]
    assert _plain(dataclasses.asdict(options)) == expected


@pytest.mark.parametrize("example", EXAMPLES["fit"], ids=_ids)
def test_fit_command_lines_parse_as_before(example):
    assert _plain(dataclasses.asdict(fit.parse_args(example["argv"]))) == example["options"]


@pytest.mark.parametrize("example", EXAMPLES["refit"], ids=_ids)
def test_refit_command_lines_parse_as_before(example):
    assert _plain(dataclasses.asdict(refit.parse_args(example["argv"]))) == example["options"]


def test_every_documented_surrogate_command_is_among_the_examples():
    """The surrogate commands the README and the docs' pages show (the README's of the time)
    are recorded ones, so the tests above cover them; tests/docs parses every document's."""
    recorded = {kind: [e["argv"] for e in EXAMPLES[kind]] for kind in ("dataset", "fit", "refit")}
    found = 0
    for doc in documents():
        if doc.name in ("RESULTS.md", "BENCHMARKS.md"):
            continue
        for line in shown_command_lines(doc.read_text()):
            kind = line.module.removeprefix("surrogate.")
            if line.mention or kind not in recorded:
                continue
            words = [("KEY" if w == "$ORACLE_ADMIN_KEY" else w) for w in line.words]
            assert words in recorded[kind], (doc.name, line.words)
            found += 1
    assert found >= 3


def test_the_environment_gives_the_key_defaults(monkeypatch):
    monkeypatch.setenv("ORACLE_API_KEY", "k")
    monkeypatch.setenv("ORACLE_ADMIN_KEY", "a")
    assert dataset.parse_args([])[1].api_key == "k"
    assert dataset.parse_args(["--api-key", "other"])[1].api_key == "other"
    options = refit.parse_args(["--distill", "c", "--out", "m.skops"])
    assert (options.api_key, options.admin_key) == ("k", "a")
    options = refit.parse_args(["--distill", "c", "--out", "m.skops", "--admin-key", "b"])
    assert options.admin_key == "b"


def _flags(help_text: str) -> set[str]:
    return set(re.findall(r"(--[a-z][a-z-]+)", help_text.split("options:")[1]))


@pytest.mark.parametrize("module", [dataset, fit, refit], ids=lambda m: m.__name__)
def test_every_old_flag_is_kept_with_a_doc_and_its_default(module):
    parser = module.build_parser()
    documented = {
        flag: action.help
        for action in parser._actions
        for flag in action.option_strings
        if action.dest != "help"
    }
    old = _flags(EXAMPLES["help_before"][module.__name__.rsplit(".", 1)[1]])
    assert old - {"--help"} <= set(documented)
    for flag, text in documented.items():
        assert text and re.search(r"\w.*\(default: .+\)$", text), (flag, text)


def test_dataset_help_shows_the_docs(capsys):
    with pytest.raises(SystemExit):
        dataset.parse_args(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for documented in (
        "--density LOW,HIGH traffic density drawn per episode (default: 0.5,2.5)",
        "--backend BACKEND link to label with: heuristic, claude, openai, surrogate, or 'chain'",
        "--api-key API_KEY the oracle's API key (default: $ORACLE_API_KEY, else unset)",
        "--policy {mixed,heuristic,random}",
        "--fresh, --no-fresh discard the parts of an earlier run (default: off)",
    ):
        assert documented in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--density", "1,2,3"], "expected LOW,HIGH or one value, got '1,2,3'"),
        (["--policy", "nope"], "invalid choice: 'nope'"),
        (["--samples", "many"], "invalid int value: 'many'"),
    ],
)
def test_bad_dataset_options_exit_2_with_the_reason(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        dataset.parse_args(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([], "the following arguments are required: --data"),
        (["--data", "d", "--model", "nope"], "invalid choice: 'nope'"),
        (["--data", "d", "--serve-model", "all"], "invalid choice: 'all'"),
        (["--data", "d", "--holdout-density", "2"], "invalid _density value: '2'"),
    ],
)
def test_bad_fit_options_exit_2_with_the_reason(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        fit.parse_args(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--epsilon", "2"], "--epsilon must be in [0, 1], got 2.0"),
        (["--samples", "0"], "--samples must be >= 1, got 0"),
        (["--chunk-episodes", "0"], "--chunk-episodes must be >= 1, got 0"),
    ],
)
def test_bad_dataset_settings_make_main_exit_2_with_the_reason(argv, message, capsys):
    assert dataset.main(argv) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--out", "m.skops"], "the following arguments are required: --distill"),
        ([], "the following arguments are required: --distill, --out"),
        (["--distill", "c", "--out", "m", "--features", "both"], "invalid choice: 'both'"),
    ],
)
def test_bad_refit_options_exit_2_with_the_reason(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        refit.parse_args(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err
