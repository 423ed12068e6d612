"""The package layering of DESIGN.md, checked on the source: who may import whom, no import
cycle between modules, and no module past the size the code review keeps them under."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("common", "oracle_service", "trainer", "surrogate", "macbf", "fakes", "benchmarks")
KNOWN = (*PACKAGES, "tests")  # tests may import anything; nothing may import tests

# What each package may import of the project's own packages (DESIGN.md, "Packages").
ALLOWED = {
    "common": set(),
    "oracle_service": set(),
    "macbf": {"common"},
    "trainer": {"oracle_service", "common"},
    "surrogate": {"oracle_service", "trainer", "common"},
    "fakes": {"oracle_service"},
    "benchmarks": {"common", "oracle_service", "trainer", "surrogate", "macbf", "fakes"},
}
MAX_LINES = 400  # "no module over about 400 lines"


def _modules() -> Iterator[tuple[str, Path]]:
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join(parts), path


def _imports(path: Path, module: str, top_level_only: bool) -> set[str]:
    """Project modules that ``path`` imports (at module level only, when asked: imports inside
    functions and under ``if TYPE_CHECKING`` do not run at import time)."""
    tree = ast.parse(path.read_text())
    nodes: list[ast.AST] = []
    if top_level_only:
        for node in tree.body:
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                continue
            nodes.extend(ast.walk(node) if isinstance(node, ast.If | ast.Try) else [node])
    else:
        nodes = list(ast.walk(tree))
    found: set[str] = set()
    is_package = path.name == "__init__.py"
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")
                anchor = anchor[: len(anchor) - node.level + (1 if is_package else 0)]
                base = ".".join([*anchor, base] if base else anchor)
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return {name for name in found if name.split(".")[0] in KNOWN}


MODULES = dict(_modules())


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_point_down_the_layers(module: str) -> None:
    package = module.split(".")[0]
    allowed = ALLOWED[package] | {package}
    wrong = sorted(
        name
        for name in _imports(MODULES[module], module, top_level_only=False)
        if not any(name == a or name.startswith(a + ".") for a in allowed)
    )
    assert not wrong, f"{module} imports {wrong}; {package} may import only {sorted(allowed)}"


def test_no_import_cycle_between_modules() -> None:
    graph = {
        module: {
            name
            for name in _imports(path, module, top_level_only=True)
            if name in MODULES and name != module
        }
        for module, path in MODULES.items()
    }
    # A package's __init__ importing its own submodules is not a cycle of concepts.
    for module, targets in graph.items():
        graph[module] = {t for t in targets if not module.startswith(t + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = [*stack[stack.index(nxt) :], nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module)


def test_no_module_past_the_size_limit() -> None:
    big = {
        str(path.relative_to(ROOT)): n
        for path in MODULES.values()
        if (n := len(path.read_text().splitlines())) > MAX_LINES
    }
    assert not big, f"modules over {MAX_LINES} lines (split them along their concepts): {big}"
