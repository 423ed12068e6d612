"""``common.cli``: a dataclass becomes a command line, its defaults and docs kept once."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from common.cli import (
    add_arguments,
    comma_ints,
    comma_list,
    field_comments,
    from_args,
    option,
    parse,
)


@dataclass
class Inner:
    fast: bool = field(
        default=True, metadata=option("the slow variant", flag="--slow", invert=True)
    )
    lanes_count: int = field(default=4, metadata=option("lanes", flag="--lanes"))


@dataclass
class Sample:
    inner: Inner = field(default_factory=Inner)  # nested: its fields are options too
    steps: int = 100  # [updates] how many to take
    rate: float = 0.5  # [1/s] a rate
    kind: Literal["a", "b"] = "a"  # which kind
    counts: tuple[int, ...] = (8, 32)  # several values
    arch: tuple[int, ...] = field(
        default=(64, 64), metadata=option("hidden sizes", parse=comma_ints, show=comma_list)
    )
    limit: int | None = None  # unset: no limit
    out: Path = Path("runs/x")  # where
    verbose: bool = False  # say more
    url: str = field(default="http://localhost", metadata=option("the URL", env="SAMPLE_URL"))
    secret: str | None = field(default=None, metadata=option(env="SAMPLE_SECRET", cli=False))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sample")
    add_arguments(parser, Sample)
    return parser


def test_no_options_give_the_dataclass_defaults(monkeypatch):
    monkeypatch.delenv("SAMPLE_URL", raising=False)
    monkeypatch.delenv("SAMPLE_SECRET", raising=False)
    assert from_args(Sample, _parser().parse_args([])) == Sample()


def test_every_kind_of_field_parses(monkeypatch):
    monkeypatch.delenv("SAMPLE_URL", raising=False)
    argv = "--slow --lanes 3 --steps 7 --rate 2 --kind b --counts 1 2 3 --arch 256,128"
    argv += " --limit 5 --out /tmp/o --verbose --url http://h:1"
    config = from_args(Sample, _parser().parse_args(argv.split()))
    assert config == Sample(
        inner=Inner(fast=False, lanes_count=3),
        steps=7,
        rate=2.0,
        kind="b",
        counts=(1, 2, 3),
        arch=(256, 128),
        limit=5,
        out=Path("/tmp/o"),
        verbose=True,
        url="http://h:1",
    )
    again = from_args(Sample, _parser().parse_args(["--no-slow", "--no-verbose"]))
    assert again.inner.fast is True and again.verbose is False


def test_environment_variables_are_defaults_and_cli_false_fields_read_them(monkeypatch):
    monkeypatch.setenv("SAMPLE_URL", "http://from-env:9")
    monkeypatch.setenv("SAMPLE_SECRET", "s3cret")
    config = from_args(Sample, _parser().parse_args([]))
    assert (config.url, config.secret) == ("http://from-env:9", "s3cret")
    assert from_args(Sample, _parser().parse_args(["--url", "http://x"])).url == "http://x"
    text = _parser().format_help()
    assert "--secret" not in text and "s3cret" not in text
    assert "$SAMPLE_URL, else http://localhost" in text and "from-env" not in text


def test_help_shows_each_fields_doc_and_default(monkeypatch):
    monkeypatch.delenv("SAMPLE_URL", raising=False)
    text = " ".join(_parser().format_help().split())  # argparse wraps lines
    for expected in (
        "--slow, --no-slow the slow variant (default: off)",
        "--lanes LANES lanes (default: 4)",
        "--steps STEPS [updates] how many to take (default: 100)",
        "--kind {a,b} which kind (default: a)",
        "--counts COUNTS [COUNTS ...] several values (default: 8 32)",
        "--arch ARCH hidden sizes (default: 64,64)",
        "--limit LIMIT unset: no limit (default: unset)",
        "--verbose, --no-verbose say more (default: off)",
    ):
        assert expected in text


def test_bad_values_are_refused_by_name(capsys):
    with pytest.raises(SystemExit):
        _parser().parse_args(["--kind", "c"])
    assert "--kind" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _parser().parse_args(["--arch", "64,x"])
    assert "expected integers separated by commas, got '64,x'" in capsys.readouterr().err


def test_a_field_without_a_syntax_is_an_error_naming_it():
    @dataclass
    class Bad:
        table: dict[str, int] = field(default_factory=dict)

    with pytest.raises(TypeError, match=r"Bad\.table: no command-line syntax"):
        add_arguments(argparse.ArgumentParser(), Bad)


def test_comments_are_read_from_the_field_lines_only():
    comments = field_comments(Sample)
    assert comments["steps"] == "[updates] how many to take"
    assert comments["inner"] == "nested: its fields are options too"
    assert "secret" not in comments  # its comment-less line gives no doc


def test_parse_returns_the_config_and_the_namespace(monkeypatch):
    monkeypatch.delenv("SAMPLE_URL", raising=False)
    config, namespace = parse(Sample, ["--steps", "3"], prog="sample")
    assert config.steps == 3 and namespace.steps == 3
