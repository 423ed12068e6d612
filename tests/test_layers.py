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
* **The service by concept.** It holds only what it serves (every module of ``oracle_service``
  is imported, through some chain, by its command or its app: a helper that only the other
  packages use belongs in ``common``); a module at its top level serves more than one of its
  folders (one that a single folder uses belongs in it); no folder of it imports the HTTP layer,
  its top (only its command does: :data:`HTTP_USERS`); and one composition root per process
  chooses each store's shared implementation (:data:`COMPOSITION_ROOTS`).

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
    "fakes": {"common", "oracle_service"},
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

#: What runs the service: its command (python -m oracle_service) and the app it serves.
SERVICE_ROOTS = ("oracle_service.__main__", "oracle_service.http.app")
#: The store concepts: each folder's ``redis`` module is its shared implementation.
STORES = ("budget", "cache", "chain_config", "jobs", "teacher")
#: The modules that choose a store's implementation, one per process that opens stores.
COMPOSITION_ROOTS = {
    "oracle_service.http.composition": "the service's (the app's lifespan)",
    "oracle_service.jobs.worker": "the label worker process's (its answer cache)",
}
#: The service's top folder, what serves HTTP: its command alone imports it (to serve the app).
HTTP_LAYER = "oracle_service.http"
HTTP_USERS = {"oracle_service.__main__"}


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


def users(known_modules: Mapping[str, Path], package: str) -> dict[str, set[str]]:
    """Each module of ``package`` -> the modules of ``package`` that import it, anywhere in
    them (a name imported from a module counts as the module)."""
    own = {m: p for m, p in known_modules.items() if m.split(".")[0] == package}
    found: dict[str, set[str]] = {m: set() for m in own}
    for module, path in own.items():
        for name in imports(path, module, [package], at_import=False):
            while name not in own and "." in name:
                name = name.rsplit(".", 1)[0]
            if name in own and name != module:
                found[name].add(module)
    return found


def unused(known_modules: Mapping[str, Path], package: str, roots: Iterable[str]) -> list[str]:
    """The modules of ``package`` that no chain of imports from ``roots`` reaches (importing
    ``a.b.c`` imports the packages ``a`` and ``a.b`` too)."""
    used_by = users(known_modules, package)
    uses: dict[str, set[str]] = {m: set() for m in used_by}
    for module, importers in used_by.items():
        for importer in importers:
            uses[importer].add(module)
    reached: set[str] = set()
    todo = list(roots)
    while todo:
        module = todo.pop()
        if module in reached or module not in uses:
            continue
        reached.add(module)
        parts = module.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]
        todo += uses[module]
    return sorted(set(uses) - reached)


def _folder(module: str, path: Path) -> str:
    """The folder of the service a module is in ('' at the top level)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or path.name == "__init__.py" else ""


def one_folders(known_modules: Mapping[str, Path], package: str) -> dict[str, str]:
    """Top-level modules of ``package`` (not its ``__main__``) that the modules of a single
    folder of it use, and nothing else of it: module -> that folder."""
    found = {}
    for module, importers in users(known_modules, package).items():
        path = known_modules[module]
        if module.count(".") != 1 or path.name in ("__init__.py", "__main__.py"):
            continue
        folders = {_folder(m, known_modules[m]) for m in importers}
        if len(folders) == 1 and "" not in folders:
            found[module] = folders.pop()
    return found


def layer_users(known_modules: Mapping[str, Path], layer: str) -> dict[str, set[str]]:
    """The modules of ``layer``'s package outside ``layer`` that import something of it, each
    -> what they import of it."""
    package = layer.split(".")[0]
    found: dict[str, set[str]] = {}
    for module, path in known_modules.items():
        if module.split(".")[0] != package or _under(module, layer):
            continue
        used = {n for n in imports(path, module, [package], at_import=False) if _under(n, layer)}
        if used:
            found[module] = used
    return found


def store_choosers(known_modules: Mapping[str, Path], package: str) -> set[str]:
    """The modules of ``package`` outside a store's folder that import its ``redis`` module."""
    importers = users(known_modules, package)
    return {
        m
        for store in STORES
        for m in importers.get(f"{package}.{store}.redis", ())
        if not _under(m, f"{package}.{store}")
    }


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


def test_the_service_holds_only_what_it_serves() -> None:
    found = unused(MODULES, "oracle_service", SERVICE_ROOTS)
    assert not found, (
        f"{found}: no module that runs the service ({', '.join(SERVICE_ROOTS)}) imports them; "
        "what only the other packages use belongs in common/"
    )


def test_a_top_level_module_of_the_service_serves_more_than_one_folder() -> None:
    found = one_folders(MODULES, "oracle_service")
    assert not found, "used by one folder alone, so they belong in it: " + ", ".join(
        f"{m} -> oracle_service/{f}/" for m, f in sorted(found.items())
    )


def test_no_folder_of_the_service_uses_the_http_layer() -> None:
    """The HTTP layer is the service's top: the jobs, the links, the stores and the domain never
    import it (what both need, the body rules, is the contract's); only the command does."""
    found = {m: u for m, u in layer_users(MODULES, HTTP_LAYER).items() if m not in HTTP_USERS}
    assert not found, f"only {sorted(HTTP_USERS)} may import {HTTP_LAYER}: " + "; ".join(
        f"{m} imports {', '.join(sorted(u))}" for m, u in sorted(found.items())
    )


def test_no_module_at_the_services_top_is_named_by_its_storage() -> None:
    """A concept's embedded and Redis implementations stand side by side in its folder, not at
    the top as ``redis_budget``, ``redis_jobs``, ... beside ``budget``, ``jobs``."""
    found = [
        m
        for m in MODULES
        if m.count(".") == 1
        and m.startswith("oracle_service.")
        and m.split(".")[1].startswith(("redis_", "sqlite_", "disk_", "shared_"))
    ]
    assert not found, f"{found}: put each in its concept's folder ({', '.join(STORES)}, ...)"


def test_one_composition_root_a_process_chooses_the_stores() -> None:
    found = store_choosers(MODULES, "oracle_service")
    assert found <= set(COMPOSITION_ROOTS), (
        f"{sorted(found - set(COMPOSITION_ROOTS))} choose a store's implementation; only the "
        f"composition roots may ({', '.join(COMPOSITION_ROOTS)})"
    )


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


def test_the_service_checks_see_unused_misplaced_modules_and_other_roots(tmp_path: Path) -> None:
    """The shape of the service before issue 28: a CLI helper in it that only a trainer
    imported, a module at the top that one folder used, and stores chosen in three modules."""
    found = _package(
        tmp_path,
        {
            "svc/__init__.py": "",
            "svc/__main__.py": "from svc.http import app\n",
            "svc/cli.py": "",
            "svc/owner.py": "",
            "svc/errors.py": "",
            "svc/http/__init__.py": "",
            "svc/http/app.py": (
                "from svc.budget import Ledger\nfrom svc import errors\n\n"
                "def later():\n    from svc.budget.redis import RedisLedger\n"
            ),
            "svc/http/wiring.py": "from svc.cache.redis import Shared\n",
            "svc/budget/__init__.py": "from svc.budget.embedded import Ledger\n",
            "svc/budget/embedded.py": "from svc.owner import Owner\nfrom svc import errors\n",
            "svc/budget/redis.py": "from svc.budget.embedded import Ledger\n",
            "svc/cache/__init__.py": "",
            "svc/cache/redis.py": "",
            "tool/__init__.py": "",
            "tool/run.py": "from svc import cli\n",
        },
    )
    # (the cache, which only the unused wiring imports, is unused with it)
    assert unused(found, "svc", ["svc.__main__"]) == [
        "svc.cache",
        "svc.cache.redis",
        "svc.cli",
        "svc.http.wiring",
    ]
    assert one_folders(found, "svc") == {"svc.owner": "budget"}
    assert store_choosers(found, "svc") == {"svc.http.app", "svc.http.wiring"}


def test_the_http_layers_users_are_found(tmp_path: Path) -> None:
    """The shape of the label worker before this check: a job's module importing the HTTP
    layer's body rules, at its top and in a function."""
    found = _package(
        tmp_path,
        {
            "svc/__init__.py": "",
            "svc/__main__.py": "from svc.http import app\n",
            "svc/errors.py": "",
            "svc/http/__init__.py": "from svc.http import app\n",
            "svc/http/app.py": "from svc.http.body import read\nfrom svc import errors\n",
            "svc/http/body.py": "",
            "svc/jobs/__init__.py": "",
            "svc/jobs/worker.py": "from svc.http.body import read\n",
            "svc/jobs/runner.py": "def later():\n    from svc import http\n",
        },
    )
    assert layer_users(found, "svc.http") == {
        "svc.__main__": {"svc.http", "svc.http.app"},
        "svc.jobs.runner": {"svc.http"},
        "svc.jobs.worker": {"svc.http.body", "svc.http.body.read"},
    }
