"""The package layering of the design page (docs/design.md), checked on the source.

* **Who may use whom.** A module uses another when it imports it — anywhere: at module level,
  inside a function, or under ``if TYPE_CHECKING`` (a type is a dependency too) — or when it
  starts it as a command, ``python -m X`` (a list or tuple literal with ``"-m"`` followed by the
  module's name, as ``subprocess`` takes it: the command runs ``X``, or ``X.__main__`` for a
  package). Both kinds of edge are held to one table, :data:`ALLOWED`.
* **No import cycle between modules**, counting the imports that run when a module is first
  imported and those under ``if TYPE_CHECKING`` (the distiller once took its options from its
  own CLI module that way); a function's deferred import is not counted.
* **One size limit**, generous: :data:`MAX_LINES`. Some 400 lines is where a review looks for a
  second concept in a module; past the limit the test fails.

The checker is tested at the end on synthetic packages, so that a check that silently sees
nothing (a cycle under ``TYPE_CHECKING``, a command started by name) cannot pass.
"""

from __future__ import annotations

import ast
import itertools
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = (
    "common", "oracle_service", "trainer", "surrogate", "macbf", "fakes", "benchmarks", "docs_gen",
)  # fmt: skip
KNOWN = (*PACKAGES, "tests")  # tests may use anything; nothing may use tests

# What the modules under each prefix may use of the project's own packages, beyond their own
# package (docs/design.md, "Packages and their layering", shows this table); a module gets
# every entry whose key is a prefix of its name. An entry is a module and everything under it.
ALLOWED: dict[str, set[str]] = {
    "common": set(),  # the standard library only
    "oracle_service": set(),
    "macbf": {"common"},
    # The wire contract, and the service's command: a trainer starts an oracle and talks HTTP.
    "trainer": {"common", "oracle_service.contract.schemas", "oracle_service.__main__"},
    # The study and the demo run the whole system: the surrogate's commands (label, fit,
    # distill) and the fake teachers, each as its own process.
    "trainer.study": {"surrogate.dataset", "surrogate.fit", "surrogate.distill", "fakes.teacher"},
    "trainer.demo": {"surrogate.dataset", "surrogate.fit"},
    "surrogate": {"common", "oracle_service", "trainer"},
    "fakes": {"oracle_service"},
    "benchmarks": {"common", "oracle_service", "trainer", "surrogate", "macbf", "fakes"},
    # The documentation's generators read the app, the settings and every program's parser.
    "docs_gen": {
        "common",
        "oracle_service",
        "trainer",
        "surrogate",
        "macbf",
        "fakes",
        "benchmarks",
    },
}
MAX_LINES = 500  # where the test fails; ~400 is where to look for a second concept


def modules(root: Path, packages: Iterable[str]) -> dict[str, Path]:
    """Every module of ``packages`` under ``root``: dotted name -> file."""
    found = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def imports(path: Path, module: str, known: Iterable[str], at_import: bool) -> set[str]:
    """Modules of the ``known`` packages that ``path`` imports: all of them, or with
    ``at_import`` those its first import runs (module level, ``if`` and ``try`` blocks) and
    those under ``if TYPE_CHECKING`` (not a function's)."""
    tree = ast.parse(path.read_text())
    nodes: list[ast.AST] = []
    if at_import:
        for node in tree.body:
            nested = isinstance(node, ast.If | ast.Try) or _type_checking(node)
            nodes.extend(ast.walk(node) if nested else [node])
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
    known = tuple(known)
    return {name for name in found if name.split(".")[0] in known}


def commands(path: Path, known: Iterable[str]) -> set[str]:
    """The modules of the ``known`` packages that ``path`` names as ``python -m X`` commands:
    ``"-m"`` followed by the name, in a list or tuple literal."""
    known = tuple(known)
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.List | ast.Tuple):
            values = [e.value if isinstance(e, ast.Constant) else None for e in node.elts]
            for flag, name in itertools.pairwise(values):
                if flag == "-m" and isinstance(name, str) and name.split(".")[0] in known:
                    found.add(name)
    return found


def command_module(name: str, known_modules: Mapping[str, Path]) -> str | None:
    """What ``python -m name`` runs: the package's ``__main__``, or the module; None when the
    project has no such module."""
    if f"{name}.__main__" in known_modules:
        return f"{name}.__main__"
    return name if name in known_modules else None


def allowed_for(module: str, table: Mapping[str, set[str]]) -> set[str]:
    own = {module.split(".")[0]}
    return own.union(*(uses for key, uses in table.items() if _under(module, key)))


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def wrong_uses(
    module: str, path: Path, known_modules: Mapping[str, Path], table: Mapping[str, set[str]]
) -> list[str]:
    """What ``module`` uses (imports, commands) that ``table`` does not allow it, each said."""
    known = {name.split(".")[0] for name in known_modules} | {"tests"}
    allowed = allowed_for(module, table)
    used = {name: "imports" for name in imports(path, module, known, at_import=False)}
    for name in commands(path, known):
        runs = command_module(name, known_modules)
        if runs is None:
            used[name] = "starts python -m, no module of the project:"
        else:
            used.setdefault(runs, f"starts (python -m {name})")
    return sorted(
        f"{how} {name}"
        for name, how in used.items()
        if "no module" in how or not any(_under(name, a) for a in allowed)
    )


def import_graph(known_modules: Mapping[str, Path]) -> dict[str, set[str]]:
    """Module -> the project modules its import runs or its types need."""
    known = {name.split(".")[0] for name in known_modules}
    graph = {
        module: {
            name
            for name in imports(path, module, known, at_import=True)
            if name in known_modules and name != module
        }
        for module, path in known_modules.items()
    }
    # A package's __init__ importing its own submodules is not a cycle of concepts.
    for module, targets in graph.items():
        graph[module] = {t for t in targets if not module.startswith(t + ".")}
    return graph


def find_cycle(graph: Mapping[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (its modules, the first again at the end), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


MODULES = modules(ROOT, PACKAGES)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_and_commands_point_down_the_layers(module: str) -> None:
    wrong = wrong_uses(module, MODULES[module], MODULES, ALLOWED)
    allowed = sorted(allowed_for(module, ALLOWED))
    assert not wrong, f"{module}: {'; '.join(wrong)}; it may use only {allowed}"


def test_no_import_cycle_between_modules() -> None:
    cycle = find_cycle(import_graph(MODULES))
    assert cycle is None, "import cycle: " + " -> ".join(cycle or ())


def test_no_module_past_the_size_limit() -> None:
    big = {
        str(path.relative_to(ROOT)): n
        for path in MODULES.values()
        if (n := len(path.read_text().splitlines())) > MAX_LINES
    }
    assert not big, f"modules over {MAX_LINES} lines (split them along their concepts): {big}"


# -- the checker on synthetic packages ------------------------------------------------------------


def _package(root: Path, files: Mapping[str, str]) -> dict[str, Path]:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return modules(root, sorted({name.split("/")[0] for name in files}))


def test_a_cycle_through_a_type_checking_import_is_found(tmp_path: Path) -> None:
    """The shape of the distill <-> distiller cycle: the domain object typed with its CLI's
    option class under TYPE_CHECKING, the CLI importing the domain object."""
    found = _package(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/distill.py": "from pkg.distiller import Distiller\n",
            "pkg/distiller.py": (
                "from typing import TYPE_CHECKING\n\n"
                "if TYPE_CHECKING:\n    from pkg.distill import DistillOptions\n"
            ),
            "pkg/leaf.py": "def later():\n    from pkg import distill\n",  # deferred: no edge
        },
    )
    assert find_cycle(import_graph(found)) == ["pkg.distill", "pkg.distiller", "pkg.distill"]
    # With the options beside the distiller, as the real package has them: no cycle.
    (tmp_path / "pkg/options.py").write_text("class DistillOptions: ...\n")
    (tmp_path / "pkg/distiller.py").write_text("from pkg.options import DistillOptions\n")
    assert find_cycle(import_graph(modules(tmp_path, ["pkg"]))) is None


def test_commands_and_type_only_imports_are_held_to_the_table(tmp_path: Path) -> None:
    found = _package(
        tmp_path,
        {
            "low/__init__.py": "",
            "low/runner.py": (
                "import subprocess, sys\n\n"
                "def run():\n"
                "    subprocess.run([sys.executable, '-m', 'high.tool', '--x'])\n"
                "    subprocess.run((sys.executable, '-m', 'high'))\n"
                "    subprocess.run([sys.executable, '-m', 'low.gone'])\n"
                "    subprocess.run([sys.executable, '-m', 'pip', 'list'])\n"  # not the project's
            ),
            "low/typed.py": (
                "from typing import TYPE_CHECKING\n\n"
                "if TYPE_CHECKING:\n    from high.tool import X\n"
            ),
            "high/__init__.py": "",
            "high/__main__.py": "",
            "high/tool.py": "import low\n",
        },
    )
    table: dict[str, set[str]] = {"low": set(), "high": {"low"}}
    assert wrong_uses("low.runner", found["low.runner"], found, table) == [
        "starts (python -m high) high.__main__",
        "starts (python -m high.tool) high.tool",
        "starts python -m, no module of the project: low.gone",
    ]
    assert wrong_uses("low.typed", found["low.typed"], found, table) == [
        "imports high.tool",
        "imports high.tool.X",
    ]
    assert wrong_uses("high.tool", found["high.tool"], found, table) == []
    # An entry for a module's prefix allows it what the package is not.
    table["low.runner"] = {"high"}
    assert wrong_uses("low.runner", found["low.runner"], found, table) == [
        "starts python -m, no module of the project: low.gone"
    ]
