"""Every command a document shows works as written: its program exists and its parser takes
the line; every variable it sets is a setting; every make target it names is in the Makefile.

The documents are the README, RESULTS.md, BENCHMARKS.md, benchmarks/NOTEBOOK.md and every page
of docs/ (``docs_gen.commands.documents``).
"""

from __future__ import annotations

import re
from collections.abc import Callable

from docs_gen import ROOT, commands, make, settings

#: Variables the documents set that are not the oracle's settings, and whose they are.
OTHER_VARIABLES = {
    "ORACLE_URL": "the trainers' and the evaluation's oracle URL (trainer.client)",
    "ORACLE_PORT": "the balancer's published port (docker-compose.yml)",
}


def shown() -> list[tuple[str, commands.Shown]]:
    return [
        (doc.relative_to(ROOT).as_posix(), line)
        for doc in commands.documents()
        for line in commands.shown_command_lines(doc.read_text(encoding="utf-8"))
        if line.module.split(".")[0] in commands.PACKAGES
    ]


def test_every_command_line_a_document_shows_is_accepted_by_its_program() -> None:
    assert ROOT / "benchmarks" / "NOTEBOOK.md" in commands.documents()  # the earlier runs' page
    found = shown()
    assert len(found) >= 100  # the documents show many: the extraction did not go blind
    assert {line.module for _, line in found} >= {
        "oracle_service", "trainer.train", "trainer.evaluate", "trainer.study", "trainer.sweep",
        "surrogate.dataset", "surrogate.fit", "surrogate.refit", "surrogate.distill", "macbf",
    }  # fmt: skip
    refused = [f"{doc}: {why}" for doc, line in found if (why := commands.check_command_line(line))]
    assert not refused, "\n".join(refused)


def test_a_command_line_its_program_refuses_is_caught() -> None:
    def check(text: str) -> str | None:
        (line,) = commands.shown_command_lines(text)
        return commands.check_command_line(line)

    block = "```sh\n.venv/bin/python -m trainer.evaluate --prompt chatty --episodes 3\n```\n"
    assert "refused by its parser" in (check(block) or "")
    assert "refused by its parser" in (
        check("```sh\npython -m trainer.train --no-such 5\n```") or ""
    )
    assert "no program trainer.trian" in (check("```sh\npython -m trainer.trian\n```") or "")
    cut = "```sh\n.venv/bin/python -m surrogate.fit --data d.parquet \\\n    --model nope\n```"
    assert "refused by its parser" in (check(cut) or "")
    # A program named in a sentence is a mention; a template's flags must exist.
    assert check("its job is `python -m trainer.study.async_run`, which") is None
    assert check("`python -m fakes.teacher --profile <p> --port <free>`") is None
    assert "no option --colour" in (check("`python -m fakes.teacher --colour <c>`") or "")
    ok = "```sh\n.venv/bin/python -m trainer.train --shaping oracle --seed 0 &   # go\n```"
    assert check(ok) is None


#: A line of a program's ``--help`` text that starts with a command: an example.
HELP_EXAMPLE = re.compile(r"^\s*(?:\S*/)?python3? -m ")


def helped(text: str) -> list[commands.Shown]:
    """The example command lines a ``--help`` text shows (its description and epilog): each line
    that starts with a ``python -m`` program, continuations joined, a usage-style optional group
    (``[--items 100000]``) read as given."""
    joined = re.sub(r"\\\n\s*", " ", text)
    lines = [
        re.sub(r"\[(--[^\[\]]*)\]", r"\1", line)
        for line in joined.splitlines()
        if HELP_EXAMPLE.match(line)
    ]
    return commands.shown_command_lines("```\n" + "\n".join(lines) + "\n```\n")


def test_every_command_line_a_programs_help_shows_is_accepted_by_its_program() -> None:
    # --help prints each program's description, its examples included; the documents' test
    # above never reads them.
    found = []
    for command in commands.commands():
        if command.parser is None:
            continue
        text = "\n\n".join(t for t in (command.parser.description, command.parser.epilog) if t)
        found += [(command.name, line) for line in helped(text)]
    assert len(found) >= 5  # the programs show some: the extraction did not go blind
    refused = [
        f"{name}: {why}" for name, line in found if (why := commands.check_command_line(line))
    ]
    assert not refused, "\n".join(refused)


def test_a_help_example_its_program_refuses_is_caught() -> None:
    text = """Run it:

    python -m trainer.evaluate --episodes 3 \\
        --prompt chatty
    .venv/bin/python -m benchmarks.label_latency [--items 100000] [--duration 20]

and see python -m trainer.train in a sentence, which is not an example.
"""
    lines = helped(text)
    assert [line.module for line in lines] == ["trainer.evaluate", "benchmarks.label_latency"]
    assert "refused by its parser" in (commands.check_command_line(lines[0]) or "")
    assert commands.check_command_line(lines[1]) is None
    (wrong,) = helped("    python -m benchmarks.label_latency [--no-such 100000]")
    assert "refused by its parser" in (commands.check_command_line(wrong) or "")


def test_every_variable_a_document_sets_is_a_setting() -> None:
    known = settings.documented(settings.page()) | set(OTHER_VARIABLES)
    wrong = []
    for doc in commands.documents():
        for piece, _ in commands.shown_code(doc.read_text(encoding="utf-8")):
            for name in re.findall(r"\b((?:ORACLE|ANTHROPIC|OPENAI)_[A-Z0-9_]+)=", piece):
                if name not in known:
                    wrong.append(f"{doc.relative_to(ROOT)}: {name}")
    assert not wrong, wrong


def test_every_make_target_a_document_shows_is_in_the_makefile() -> None:
    targets = set(make.phony((ROOT / "Makefile").read_text())) | {".venv/.installed"}
    wrong = []
    for doc in commands.documents():
        for piece, _ in commands.shown_code(doc.read_text(encoding="utf-8")):
            for target in re.findall(r"(?:^|[\s(])make ([a-z.][\w./-]*)", piece):
                if target not in targets and not target.endswith("-"):  # make bench-*
                    wrong.append(f"{doc.relative_to(ROOT)}: make {target}")
    assert not wrong, wrong


CURL = re.compile(r"\bcurl\s+(.*?)\b(?:localhost|127\.0\.0\.1):\d+(/[^\s\"'?]*)([^\n]*)")


def curled(text: str) -> list[tuple[str, str]]:
    """(method, path) of every ``curl`` a document shows: GET, POST when the line sends data,
    or its ``-X``."""
    found = []
    for piece, _ in commands.shown_code(text):
        for before, path, after in CURL.findall(piece):
            flags = f" {before} {after}"
            method = re.search(r"-X\s+([A-Z]+)", flags)
            found.append(
                (method.group(1) if method else ("POST" if " -d " in flags else "GET"), path)
            )
    return found


def served(app: object) -> Callable[[str, str], bool]:
    """Whether the app serves ``method path`` (an id such as ``3f2c…`` stands for a path
    parameter)."""
    routes = [
        (re.compile("^" + re.sub(r"\{[^/]+\}", "[^/]+", route.path) + "$"), route.methods)
        for route in app.routes  # type: ignore[attr-defined]
        if getattr(route, "methods", None)
    ]
    return lambda method, path: any(rx.match(path) and method in m for rx, m in routes)


def test_every_route_a_document_curls_is_a_route_of_the_oracle() -> None:
    from docs_gen import http

    serves = served(http.app())
    found = [(doc, m, p) for doc in commands.documents() for m, p in curled(doc.read_text())]
    assert len(found) >= 15
    wrong = [f"{doc.relative_to(ROOT)}: {m} {p}" for doc, m, p in found if not serves(m, p)]
    assert not wrong, wrong
    shown = (
        "```sh\ncurl -s -X PUT localhost:8000/recommend\ncurl -s localhost:8000/label/3f2c…\n```"
    )
    assert [serves(m, p) for m, p in curled(shown)] == [False, True]
