"""A sweep's grid: seeds × grid options × fixed train options, expanded into trials and checked
against ``trainer.train``'s own command line before anything starts (no Ray needed here).

A **trial** is one ``trainer.train`` run: its name (``seed-0_shaping-oracle``, its run
directory's name too), its grid values and its train options (every option but ``--seed``,
``--out`` and ``--oracle-url``, which the sweep sets: see :func:`trainer.launch.train_command`).
"""

from __future__ import annotations

import argparse
import difflib
import itertools
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.cli import add_arguments, from_args
from trainer.launch import train_command
from trainer.sweep.names import trial_name
from trainer.train import TrainConfig

# Set by the sweep for every trial, never by the grid or the train options.
OWNED = {
    "--seed": "give the seeds with --seeds (or seeds = [...] in the file)",
    "--out": "each trial's run directory is <out>/runs/<trial>",
    "--oracle-url": "give it to the sweep: --oracle-url",
    "--config": "give the options themselves",
    "--resume": "a retried or resumed trial resumes by itself",
}
TRUE = {"on", "true", "yes", "1"}
FALSE = {"off", "false", "no", "0"}


class SweepError(ValueError):
    """A sweep that cannot be run as given (bad grid, file or train option)."""


class _Parser(argparse.ArgumentParser):
    """``trainer.train``'s options, exact names only (no abbreviations), errors raised."""

    def error(self, message: str) -> Any:  # argparse would print and exit
        raise SweepError(message)


def train_parser() -> _Parser:
    parser = _Parser(prog="trainer.train", allow_abbrev=False, add_help=False)
    add_arguments(parser, TrainConfig)
    return parser


@dataclass(frozen=True)
class Trial:
    name: str
    values: dict[str, Any]  # the grid's values of this trial: {"seed": 0, "shaping": "oracle"}
    seed: int
    options: list[str]  # train options of this trial, grid values last

    def command(self, run_dir: Path, oracle_url: str) -> list[str]:
        return train_command(self.seed, run_dir, oracle_url, self.options)


@dataclass
class Sweep:
    """What to run: ``seeds`` × every combination of ``grid``, each with ``train`` options."""

    seeds: list[int] = field(default_factory=lambda: [0])
    grid: dict[str, list[str]] = field(default_factory=dict)  # option name -> values (text)
    train: list[str] = field(default_factory=list)  # train options of every trial (argv)

    def to_dict(self) -> dict[str, Any]:
        return {"seeds": self.seeds, "grid": self.grid, "train": self.train}


def parse_seeds(text: str) -> list[int]:
    """``--seeds 0,1,2``: integers (``random`` is refused: a retried trial must keep its seed)."""
    items = [x.strip() for x in text.split(",")]
    if not text.strip() or any(not x for x in items):
        raise SweepError(f"--seeds {text!r}: give integers separated by commas, e.g. 0,1,2")
    try:
        seeds = [int(x) for x in items]
    except ValueError:
        raise SweepError(f"--seeds {text!r}: seeds must be integers, e.g. 0,1,2") from None
    return seeds


def parse_grid(items: Sequence[str]) -> dict[str, list[str]]:
    """``--grid KEY=V1,V2`` options into ``{KEY: [V1, V2]}``."""
    grid: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = _canonical(key)
        if not sep or not key:
            raise SweepError(f"--grid {item!r}: expected OPTION=VALUE1,VALUE2,...")
        if key in grid:
            raise SweepError(f"--grid {key} is given twice: give all its values in one --grid")
        grid[key] = [v.strip() for v in values.split(",")]
    return grid


def load_file(path: Path) -> Sweep:
    """A sweep file: ``seeds = [..]``, ``[grid] option = [values]``, ``[train] option = value``."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SweepError(f"{path}: {exc}") from exc
    unknown = sorted(set(data) - {"seeds", "grid", "train"})
    if unknown:
        raise SweepError(f"{path}: unknown key(s) {unknown}; a sweep file has seeds, [grid], "
                         "[train]")  # fmt: skip
    sweep = Sweep()
    if "seeds" in data:
        seeds = data["seeds"]
        if not isinstance(seeds, list) or not all(type(s) is int for s in seeds) or not seeds:
            raise SweepError(f"{path}: seeds must be a non-empty list of integers, got {seeds!r}")
        sweep.seeds = seeds
    for table in ("grid", "train"):
        if not isinstance(data.get(table, {}), dict):
            raise SweepError(f"{path}: [{table}] must be a table of option = value")
    for key, values in data.get("grid", {}).items():
        if not isinstance(values, list):
            raise SweepError(f"{path}: grid.{key} must be a list of values, got {values!r}")
        sweep.grid[_canonical(key)] = [_text(v, f"{path}: grid.{key}") for v in values]
    parser = train_parser()
    for key, value in data.get("train", {}).items():
        sweep.train += option_tokens(parser, key, _text(value, f"{path}: train.{key}"))
    return sweep


def _text(value: Any, where: str) -> str:
    """A TOML value as the command line writes it (lists: comma separated, booleans: on/off)."""
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, int | float | str):
        return str(value)
    if isinstance(value, list) and all(isinstance(v, int | float | str) for v in value):
        return ",".join(str(v) for v in value)
    raise SweepError(f"{where}: {value!r} is not a value of a train option")


def _action(parser: _Parser, key: str) -> argparse.Action:
    flag = "--" + key.strip().lstrip("-").replace("_", "-")
    if flag in OWNED:
        raise SweepError(f"{flag} cannot be swept or fixed: {OWNED[flag]}")
    action = parser._option_string_actions.get(flag)
    if action is None:
        known = [s for s in parser._option_string_actions if s.startswith("--")]
        close = difflib.get_close_matches(flag, known, n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise SweepError(f"trainer.train has no option {flag}{hint}; see "
                         "python -m trainer.train --help")  # fmt: skip
    return action


def option_tokens(parser: _Parser, key: str, value: str) -> list[str]:
    """The command-line tokens that give train option ``key`` the value ``value``."""
    action = _action(parser, key)
    flag = action.option_strings[0]
    if action.nargs == 0:  # a boolean: --x / --no-x
        if value.lower() in TRUE:
            return [flag]
        if value.lower() in FALSE:
            return ["--no-" + flag.removeprefix("--")]
        raise SweepError(f"{flag} is on or off, got {value!r}")
    if action.nargs == "+":
        return [flag, *value.split()]
    return [flag, value]


def _check_options(parser: _Parser, options: Sequence[str], where: str) -> None:
    """Refuse the options the sweep sets, and unknown ones (no abbreviations)."""
    for token in options:
        if not token.startswith("--"):
            continue
        flag = token.split("=", 1)[0]
        if flag in OWNED:
            raise SweepError(f"{where}: {flag} is set by the sweep: {OWNED[flag]}")
        if flag not in parser._option_string_actions:
            _action(parser, flag)  # raises with the nearest names


def expand(sweep: Sweep) -> list[Trial]:
    """Every trial of ``sweep``, each checked by ``trainer.train``'s parser and TrainConfig;
    raises SweepError naming the option and the trial."""
    if not sweep.seeds:
        raise SweepError("no seeds: give --seeds 0,1,...")
    if len(set(sweep.seeds)) != len(sweep.seeds):
        raise SweepError(f"seeds {sweep.seeds} repeat one")
    parser = train_parser()
    _check_options(parser, sweep.train, "train options")
    keys = list(sweep.grid)
    per_key: list[list[list[str]]] = []
    for key in keys:
        given = sweep.grid[key]
        if not given or any(v == "" for v in given):
            raise SweepError(f"grid {key}: no value, or an empty one, in {given!r}")
        if len(set(given)) != len(given):
            raise SweepError(f"grid {key}: {given} repeats a value")
        per_key.append([option_tokens(parser, key, v) for v in given])
        flags = _action(parser, key).option_strings  # a boolean's --x and --no-x
        if any(t.split("=", 1)[0] in flags for t in sweep.train):
            raise SweepError(f"{flags[0]} is both in the grid and in the train options")
    trials, names = [], set()
    for seed in sweep.seeds:
        for combo in itertools.product(*(range(len(sweep.grid[k])) for k in keys)):
            values: dict[str, Any] = {"seed": seed}
            options = list(sweep.train)
            for key, index in zip(keys, combo, strict=True):
                values[_canonical(key)] = sweep.grid[key][index]
                options += per_key[keys.index(key)][index]
            trial = Trial(trial_name(values), values, seed, options)
            if trial.name in names:
                raise SweepError(f"two trials would share the directory name {trial.name}")
            names.add(trial.name)
            trials.append(trial)
    return trials


def _canonical(key: str) -> str:
    return key.strip().lstrip("-").replace("-", "_")


def check(trials: Sequence[Trial], runs: Path, oracle_url: str) -> list[TrainConfig]:
    """The TrainConfig of every trial as ``trainer.train`` would build it; raises SweepError
    with ``trainer.train``'s own message (bad value, refused combination)."""
    parser = train_parser()
    configs = []
    for trial in trials:
        argv = trial.command(runs / trial.name, oracle_url)[3:]  # after "python -m trainer.train"
        try:
            config = from_args(TrainConfig, parser.parse_args(argv))
        except SweepError as exc:
            raise SweepError(f"trial {trial.name}: {exc}") from None
        except (ValueError, TypeError) as exc:
            raise SweepError(f"trial {trial.name}: invalid configuration: {exc}") from None
        configs.append(config)
    return configs
