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
_FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.MULTILINE | re.DOTALL)
_SPAN = re.compile(r"`([^`\n]+(?:\n[^`\n]+)*)`")


def shown_code(text: str) -> list[tuple[str, bool]]:
    """The shell a document shows, each piece with whether it is an inline code span: each line
    of its fenced blocks (continuations joined, the comment taken off) and each inline code
    span (joined where it wraps a line)."""
    pieces = []
    for block in _FENCE.findall(text):
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            pieces.append((re.split(r"(?:^|\s)#", line, maxsplit=1)[0], False))
    outside = _FENCE.sub("", text)
    for span in _SPAN.findall(outside):  # a module name wrapped after its dot: one word
        pieces.append((" ".join(re.sub(r"(\w\.)\n\s*(?=\w)", r"\1", span).split()), True))
    return pieces


@dataclass(frozen=True)
class Shown:
    module: str
    words: list[str]
    inline: bool  # in a sentence's code span, not a block of shell

    @property
    def mention(self) -> bool:
        """The program named in a sentence, without its arguments: not a command line."""
        return self.inline and not self.words


def shown_command_lines(text: str) -> list[Shown]:
    """Every ``python -m MODULE ARGS`` that ``text`` (a document) shows in its code, a
    trailing ``&`` and what follows a pipe or a redirection taken off."""
    found = []
    for piece, inline in shown_code(text):
        for module, rest in _SHOWN.findall(piece):
            rest = rest.strip().removesuffix("&").strip()
            try:
                words = shlex.split(rest)
            except ValueError:
                words = rest.split()
            for stop in ("|", ">>", ">", "2>&1", "&&", ";", "&"):
                if stop in words:
                    words = words[: words.index(stop)]
            found.append(Shown(module.rstrip("."), words, inline))
    return found


_PLACEHOLDER = re.compile(r"<[^<>]+>")


def check_command_line(shown: Shown) -> str | None:
    """Why the command line a document shows would be refused by its program's parser, or
    None when it parses. A mention of a program needs the program only; a template (a word
    such as ``<port>``) needs each of its flags to be one of the program's."""
    known = set(programs())
    if shown.module not in known:
        return f"no program {shown.module} (known: {', '.join(sorted(known))})"
    if shown.mention:
        return None
    caught = catch_parser(shown.module, shown.words)
    if caught is None:
        return None  # it parses nothing (or prints a usage line): nothing to check
    parser, words = caught
    line = f"python -m {shown.module} {shlex.join(shown.words)}"
    if any(_PLACEHOLDER.search(w) for w in words):
        flags = {f for a in parser._actions for f in a.option_strings}
        unknown = [w for w in words if w.startswith("--") and w.split("=")[0] not in flags]
        return f"{line}: no option {', '.join(unknown)}" if unknown else None
    try:
        with contextlib.redirect_stderr(_Discard()):
            parser.parse_known_args(words) if _takes_rest(parser) else parser.parse_args(words)
    except SystemExit as exc:
        return f"{line}: refused by its parser (exit {exc.code})"
    return None


def _takes_rest(parser: argparse.ArgumentParser) -> bool:
    return any(a.nargs == argparse.REMAINDER for a in parser._actions)


class _Discard:
    def write(self, _: str) -> int:
        return 0

    def flush(self) -> None:
        pass


def documents() -> list[Path]:
    """The documents whose commands must work as written: the README, the hand-written pages
    that the site includes, and every page of docs/."""
    return [ROOT / "README.md", ROOT / "RESULTS.md", ROOT / "BENCHMARKS.md",
            ROOT / "benchmarks" / "NOTEBOOK.md",
            *sorted((ROOT / "docs").rglob("*.md"))]  # fmt: skip
