"""The command-line reference, from every ``python -m`` command's own argparse parser.

The commands are found, not listed: every module of the project's packages that runs as a
program (a ``__main__.py``, or a module with an ``if __name__ == "__main__":`` guard) and has a
``main``. Each one's parser is caught as its ``main(["--help"])`` starts to parse (nothing else
of ``main`` runs), so the page shows exactly the options, defaults and docs that ``--help``
shows: for the dataclass CLIs (``common.cli``), the fields' docs and defaults.

:func:`check_command_line` parses a command line that a document shows with the same parser,
so that ``tests/docs`` can hold every documented command to what the code accepts.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import inspect
import re
import shlex
import signal
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from docs_gen import ROOT, cell

#: The packages whose programs are documented, in the page's order.
PACKAGES = ("oracle_service", "trainer", "surrogate", "macbf", "fakes", "benchmarks", "docs_gen")
#: Programs that dispatch to subcommands without argparse: their subcommands.
SUBCOMMANDS = {"macbf": ("train", "evaluate", "select")}
_GUARD = re.compile(r'^if __name__ == "__main__":', re.MULTILINE)


class _Caught(BaseException):
    def __init__(self, parser: argparse.ArgumentParser, words: list[str]) -> None:
        super().__init__()
        self.parser, self.words = parser, words


@dataclass(frozen=True)
class Command:
    module: str  # what follows "python -m"
    sub: tuple[str, ...]  # a subcommand's words (macbf train)
    parser: argparse.ArgumentParser | None
    summary: str

    @property
    def name(self) -> str:
        return " ".join(("python -m", self.module, *self.sub))


def programs() -> list[str]:
    """Every module of :data:`PACKAGES` that runs with ``python -m``."""
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__main__":
                found.append(".".join(parts[:-1]))
            elif parts[-1] != "__init__" and _GUARD.search(path.read_text(encoding="utf-8")):
                found.append(".".join(parts))
    return found


@contextlib.contextmanager
def _catching() -> Iterator[None]:
    """While inside: a parser that starts to parse raises :class:`_Caught` instead; the
    signal handlers a ``main`` sets before it parses are put back."""
    original = argparse.ArgumentParser.parse_known_args
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def catch(self: argparse.ArgumentParser, args: Any = None, namespace: Any = None) -> Any:
        raise _Caught(self, sys.argv[1:] if args is None else list(args))

    argparse.ArgumentParser.parse_known_args = catch  # type: ignore[method-assign]
    try:
        yield
    finally:
        argparse.ArgumentParser.parse_known_args = original  # type: ignore[method-assign]
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def _argv(argv: list[str]) -> Iterator[None]:
    """``sys.argv`` for a ``main()`` that reads it."""
    saved = sys.argv
    sys.argv = argv
    try:
        yield
    finally:
        sys.argv = saved


def catch_parser(module: str, argv: list[str]) -> tuple[argparse.ArgumentParser, list[str]] | None:
    """The parser that ``module``'s ``main(argv)`` parses with, and the words it is given
    (``main`` may take some off first: a subcommand, what follows ``--``); None when ``main``
    parses nothing."""
    main = getattr(_program(module), "main", None)
    if main is None:
        return None
    takes_argv = bool(inspect.signature(main).parameters)
    with _catching(), _argv([module, *argv]):
        try:
            main(argv) if takes_argv else main()
        except _Caught as caught:
            return caught.parser, caught.words
        except SystemExit:
            return None
    return None


def _program(module: str) -> Any:
    """The module that ``python -m module`` runs: a package's ``__main__``."""
    imported = importlib.import_module(module)
    if hasattr(imported, "__path__") and (Path(imported.__path__[0]) / "__main__.py").exists():
        return importlib.import_module(module + ".__main__")
    return imported


def commands() -> list[Command]:
    found = []
    for module in programs():
        parent, _, last = module.rpartition(".")
        if last in SUBCOMMANDS.get(parent, ()):
            continue  # the same program as "python -m parent last", listed there
        doc = (inspect.getdoc(_program(module)) or "").split("\n\n")[0]
        subs: list[tuple[str, ...]] = [(s,) for s in SUBCOMMANDS.get(module, ())]
        for sub in subs or [()]:
            caught = catch_parser(module, [*sub, "--help"])
            parser = caught[0] if caught else None
            summary = (parser.description if parser and parser.description else doc) or ""
            found.append(Command(module, sub, parser, summary.split("\n\n")[0]))
    return found


def _rows(parser: argparse.ArgumentParser) -> list[str]:
    formatter = parser._get_formatter()
    rows = []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS:
            continue
        invocation = formatter._format_action_invocation(action)
        shown = formatter._expand_help(action) if action.help else ""
        default = action.default
        if "default" not in shown and default not in (None, False, argparse.SUPPRESS, []):
            shown = f"{shown} (default: {default})".strip()
        rows.append(f"| `{cell(invocation)}` | {cell(shown)} |")
    return rows


def anchor(command: Command) -> str:
    return "-".join([*command.module.split("."), *command.sub]).replace("_", "-")


def page() -> str:
    lines = [
        "# Command-line reference",
        "",
        "<!-- Generated by docs_gen/commands.py from each command's parser at every build:",
        "     edit the dataclass fields (their docs and defaults) or the parsers, not this page.",
        "-->",
        "",
        "Every program of the project, as its `--help` shows it (run them with "
        "`.venv/bin/python -m ...`). The dataclass CLIs take one `--field-name` per field, "
        "their docs and defaults from the dataclass itself; on/off options take both "
        "spellings (`--progress`, `--no-progress`).",
        "",
    ]
    listed = commands()
    for package in PACKAGES:
        mine = [c for c in listed if c.module.split(".")[0] == package]
        if not mine:
            continue
        lines += [f"## {package}", ""]
        for c in mine:
            lines += [f"### `{c.name}` {{ #{anchor(c)} }}", ""]
            if c.summary:
                lines += [" ".join(c.summary.split()), ""]
            if c.parser is None:
                lines += ["No options.", ""]
                continue
            rows = _rows(c.parser)
            if rows:
                lines += ["| option | what, and its default |", "|---|---|", *rows, ""]
    return "\n".join(lines).rstrip() + "\n"


_SHOWN = re.compile(r"(?:^|[\s;&|(])(?:\S*/)?python3? -m ([A-Za-z_][\w.]*)([^\n]*)")


def shown_command_lines(text: str) -> list[tuple[str, list[str]]]:
    """Every ``python -m MODULE ARGS`` line in ``text`` (a document's), its continuation lines
    joined, its comment and a trailing ``&`` taken off, shell variables left as they are."""
    joined = re.sub(r"\\\n\s*", " ", text)
    found = []
    for module, rest in _SHOWN.findall(joined):
        rest = rest.split(" #", 1)[0].split("`", 1)[0].strip().removesuffix("&").strip()
        try:
            words = shlex.split(rest)
        except ValueError:
            words = rest.split()
        for stop in ("|", ">>", ">", "&&", ";"):
            if stop in words:
                words = words[: words.index(stop)]
        found.append((module, words))
    return found


def check_command_line(module: str, argv: list[str]) -> str | None:
    """Why ``python -m module argv`` would be refused by its parser, or None when it parses."""
    known = set(programs())
    if module not in known:
        return f"no program {module} (known: {', '.join(sorted(known))})"
    caught = catch_parser(module, argv)
    if caught is None:
        return None  # it parses nothing (or a usage line): nothing to check
    parser, words = caught
    try:
        with contextlib.redirect_stderr(_Discard()):
            parser.parse_known_args(words) if _takes_rest(parser) else parser.parse_args(words)
    except SystemExit as exc:
        return f"{module} {shlex.join(argv)}: refused by its parser (exit {exc.code})"
    return None


def _takes_rest(parser: argparse.ArgumentParser) -> bool:
    return any(a.nargs == argparse.REMAINDER for a in parser._actions)


class _Discard:
    def write(self, _: str) -> int:
        return 0

    def flush(self) -> None:
        pass


def documents() -> list[Path]:
    """The documents whose commands must work as written: the README, the root's pages that
    the site includes, and every page of docs/."""
    return [ROOT / "README.md", ROOT / "RESULTS.md", ROOT / "BENCHMARKS.md",
            *sorted((ROOT / "docs").rglob("*.md"))]  # fmt: skip
