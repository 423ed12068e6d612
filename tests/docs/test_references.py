"""The HTTP, settings, command-line and make references are written from the code: every
route, setting, flag and target is on its page, and one added to the code appears there."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from fastapi.routing import APIRoute
from pydantic import Field

from docs_gen import ROOT, commands, http, layout, make, settings
from oracle_service.settings import Settings


def test_every_route_of_the_app_is_in_the_http_reference() -> None:
    app = http.app()
    page = http.page(app)
    paths = {route.path for route in app.routes if hasattr(route, "path")}
    assert "/recommend" in paths and "/docs" in paths
    missing = [p for p in sorted(paths) if f"`{p}`" not in page]
    assert not missing, f"routes missing from the HTTP reference: {missing}"
    for route in app.routes:
        if isinstance(route, APIRoute) and route.include_in_schema:
            for method in route.methods:
                assert f"### `{method} {route.path}`" in page, (method, route.path)


def test_a_route_added_to_the_app_appears_by_itself() -> None:
    app = http.app()

    @app.get("/added-for-this-test", summary="A route the test adds")
    def added() -> dict[str, str]:
        return {}

    @app.get("/hidden-for-this-test", include_in_schema=False)
    def hidden() -> dict[str, str]:
        """A route left out of the schema."""
        return {}

    page = http.page(app)
    assert "### `GET /added-for-this-test`" in page and "A route the test adds" in page
    assert "| GET | `/hidden-for-this-test` | A route left out of the schema. |" in page


def test_every_setting_is_in_the_settings_reference_with_its_description() -> None:
    page = settings.page()
    documented = settings.documented(page)
    for name, info in Settings.model_fields.items():
        variable = settings.variable(name, info)
        assert variable in documented, variable
        row = next(line for line in page.splitlines() if line.startswith(f"| `{variable}` |"))
        assert info.description and settings.UNIT.sub("", info.description)[:40] in row
    assert {"ORACLE_CHAIN", "ANTHROPIC_API_KEY", "OPENAI_BASE_URL"} <= documented
    chain = next(e for e in settings.entries() if e.variable == "ORACLE_CHAIN")
    assert chain.default.startswith("cache,heuristic; cache,surrogate,claude,heuristic when")
    timeout = next(e for e in settings.entries() if e.variable == "ORACLE_LLM_TIMEOUT")
    assert (timeout.unit, timeout.default, timeout.bounds) == ("s", "`30`", "> 0")


def test_every_number_among_the_settings_has_its_unit() -> None:
    """A number's unit is the leading ``[unit]`` of its field's description (seconds, calls,
    bytes, a probability...): the reference's unit column is never empty for one."""
    numbers = [e for e in settings.entries() if {"integer", "number"} & set(e.type.split(" or "))]
    assert len(numbers) >= 20
    unitless = [e.variable for e in numbers if not e.unit]
    assert not unitless, f"numbers without a [unit] in their description: {unitless}"


def test_a_setting_added_to_the_class_appears_by_itself() -> None:
    class More(Settings):
        added_for_this_test_s: float = Field(default=2.5, ge=1.0, description="[s] a new one")

    page = settings.page(More)
    assert "| `ORACLE_ADDED_FOR_THIS_TEST_S` | number | `2.5` | s | ≥ 1 | a new one |" in page


def test_every_program_and_every_flag_is_in_the_command_reference() -> None:
    page = commands.page()
    found = commands.commands()
    assert {c.name for c in found} >= {
        "python -m oracle_service", "python -m trainer.train", "python -m trainer.evaluate",
        "python -m surrogate.distill", "python -m macbf train", "python -m trainer.sweep",
    }  # fmt: skip
    for command in found:
        assert f"### `{command.name}`" in page, command.name
        section = page.split(f"### `{command.name}`", 1)[1].split("\n### ", 1)[0]
        for action in command.parser._actions if command.parser else []:
            if action.help == argparse.SUPPRESS:  # hidden from --help: internal
                continue
            for flag in action.option_strings:
                if flag not in ("-h", "--help"):
                    assert re.search(rf"`[^`]*{re.escape(flag)}\b", section), (command.name, flag)


def test_a_program_that_is_not_in_the_reference_is_found(tmp_path: Path) -> None:
    """Programs are discovered, not listed: every module that runs as one is documented."""
    modules = set(commands.programs())
    for path in (ROOT / "trainer").rglob("*.py"):
        if 'if __name__ == "__main__":' in path.read_text():
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__main__" else parts)
            assert name in modules, name


def test_a_flag_added_to_a_parser_is_a_row() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--added-for-this-test", type=int, default=7, help="a new flag")
    rows = commands._rows(parser)
    assert "| `--added-for-this-test ADDED_FOR_THIS_TEST` | a new flag (default: 7) |" in rows


def test_every_module_of_the_design_page_says_what_it_holds() -> None:
    """The design page's module tables list every module of every package (found, not
    listed), each with the first paragraph of its docstring: none may be empty."""
    tables = layout.modules()
    rows = [line for line in tables.splitlines() if line.startswith("| `")]
    modules = [p for package in layout.packages() for p in (ROOT / package).rglob("*.py")]
    assert len(rows) >= len(modules) - len(layout.packages()) > 100
    empty = [row.split("`")[1] for row in rows if row.rstrip().endswith("|  |")]
    assert not empty, f"modules without a docstring on the design page: {empty}"


def test_every_make_target_is_in_the_make_reference() -> None:
    page = make.page()
    for target in make.phony((ROOT / "Makefile").read_text()):
        assert f"| `make {target}` |" in page, target
    assert "| `make docs` |" in page and "| `make bench-replicas` |" in page
