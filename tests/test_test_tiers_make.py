"""The test tiers as the Makefile runs them, and the helpers the tests share, one of each
(issue 28: ``make test`` ran no lint; ``wait_done`` stood in three copies, ``free_port`` in
five)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("common", "oracle_service", "trainer", "surrogate", "macbf", "fakes", "benchmarks")


def recipe(makefile: str, target: str) -> tuple[list[str], list[str]]:
    """A target's prerequisites and its recipe's lines."""
    lines = makefile.splitlines()
    for n, line in enumerate(lines):
        if line.startswith(f"{target}:"):
            body = []
            for later in lines[n + 1 :]:
                if not later.startswith("\t"):
                    break
                body.append(later.strip())
            return line.split(":", 1)[1].split(), body
    raise AssertionError(f"the Makefile has no target {target}")


def marks(line: str) -> str | None:
    """The marker expression of a pytest command line (``-m "not slow"``, ``-m serial``)."""
    found = re.search(r'-m ("([^"]*)"|[^\s"]+)', line.split("pytest", 1)[1])
    return None if found is None else found.group(2) or found.group(1)


def test_make_test_runs_lint_and_the_whole_suite_and_test_fast_leaves_the_slow_out() -> None:
    makefile = (ROOT / "Makefile").read_text()
    needs, body = recipe(makefile, "test")
    assert "lint" in needs
    assert [marks(line) for line in body if "pytest" in line] == ["not serial", "serial"]
    _, fast = recipe(makefile, "test-fast")
    chosen = [marks(line) for line in fast if "pytest" in line]
    assert chosen and all("not slow" in c for c in chosen)
    _, lint = recipe(makefile, "lint")
    assert any("ruff check" in line for line in lint) and any("mypy" in line for line in lint)


def definitions(name: str) -> list[str]:
    """Where the project (its packages and tests/) defines a function called ``name``."""
    found = []
    for folder in (*PACKAGES, "tests"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name in (
                    name,
                    f"_{name}",
                ):
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    return found


def test_one_free_port_and_one_wait_done() -> None:
    for name in ("free_port", "wait_done"):
        found = definitions(name)
        assert len(found) == 1, f"{name} defined {len(found)} times: {found}"
