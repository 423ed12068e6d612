"""One contract suite per store protocol, the design page's table of them, and the stores used
through their protocols alone (issue 28: only the ledger had a contract test over both
implementations, the SQLite job store none; ``deps.py`` and the LLM link typed the ledger as the
SQLite class, false under Redis; ``app.py`` as a union of the two).

* Each protocol of ``test_protocols.PROTOCOLS`` has exactly one suite in this folder: a module
  that imports the protocol and every implementation of it and parametrises its tests over
  both (``tests.helpers.stores.both_implementations``).
* The design page's table of the stores (docs/design.md, "The stores") names each protocol with
  its implementations and its suite, and every name in it is one of the code.
* Outside a store's folder only the composition roots (``tests/test_layers.py``'s
  ``COMPOSITION_ROOTS``) import a store's implementation, by its module or by its class's name:
  everything else holds a store by its protocol.

Each check is also run on a synthetic shape of the old code, so that one that sees nothing
cannot pass. All read the source (no process, no server).
"""

from __future__ import annotations

import ast
import importlib
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

from tests.oracle_service.contracts.test_protocols import PROTOCOLS
from tests.test_layers import COMPOSITION_ROOTS, MODULES, ROOT, imports, modules

SUITES = Path(__file__).resolve().parent
DESIGN = ROOT / "docs" / "design.md"


def _imported_names(tree: ast.Module) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            found.update(alias.name for alias in node.names)
    return found


def suites_of(folder: Path, protocols: Mapping[str, Iterable[str]]) -> dict[str, list[str]]:
    """Protocol name -> the modules of ``folder`` that say they are its contract (their
    docstring opens "The contract of" the protocol), import it and all its implementations,
    and call ``both_implementations``: its contract suites."""
    found: dict[str, list[str]] = {name: [] for name in protocols}
    for path in sorted(folder.glob("test_*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        names = _imported_names(tree)
        opening = (ast.get_docstring(tree) or "").split("\n\n")[0]
        of = re.match(r"The contract of :class:`[\w.]*?(\w+)`", opening)
        parametrised = any(
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id == "both_implementations"
            for node in ast.walk(tree)
        )
        for protocol, implementations in protocols.items():
            said = of is not None and of.group(1) == protocol
            if said and parametrised and {protocol, *implementations} <= names:
                found[protocol].append(path.name)
    return found


def _names(protocols: Mapping[type, tuple[type, ...]]) -> dict[str, list[str]]:
    return {p.__name__: [i.__name__ for i in impls] for p, impls in protocols.items()}


def test_each_store_protocol_has_exactly_one_contract_suite_over_both() -> None:
    found = suites_of(SUITES, _names(PROTOCOLS))
    wrong = {p: s for p, s in found.items() if len(s) != 1}
    assert not wrong, f"each protocol needs one contract suite over both implementations: {wrong}"


def test_a_protocol_with_no_suite_or_two_is_found(tmp_path: Path) -> None:
    """Before issue 28: a ledger suite, and the job store tested on Redis alone."""
    (tmp_path / "test_ledger.py").write_text(
        '"""The contract of :class:`oracle_service.budget.Ledger`."""\n'
        "from oracle_service.budget import BudgetLedger, Ledger\n"
        "from oracle_service.budget.redis import RedisBudgetLedger\n"
        "from tests.helpers.stores import both_implementations\n"
        "ledgers = both_implementations('sqlite', make)\n"
    )
    (tmp_path / "test_ledger_again.py").write_text((tmp_path / "test_ledger.py").read_text())
    (tmp_path / "test_redis_jobs.py").write_text(
        '"""The contract of :class:`oracle_service.jobs.JobStore`."""\n'
        "from oracle_service.jobs import JobStore\nfrom oracle_service.jobs.redis import "
        "RedisJobStore\n"
    )
    protocols = {"Ledger": ["BudgetLedger", "RedisBudgetLedger"], "JobStore": ["SqliteJobStore"]}
    assert suites_of(tmp_path, protocols) == {
        "Ledger": ["test_ledger.py", "test_ledger_again.py"],
        "JobStore": [],
    }


def stores_table(markdown: str) -> list[list[str]]:
    """The rows of the design page's table of the stores, each as its code spans in order."""
    section = markdown.split("## The stores", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "`" in line]
    return [re.findall(r"`([^`]+)`", row) for row in rows[1:]]  # the header names the folder


def test_the_design_pages_table_names_each_store_its_implementations_and_suite() -> None:
    named: dict[str, list[str]] = {}
    for codes in stores_table(DESIGN.read_text(encoding="utf-8")):
        dotted = [c for c in codes if not c.endswith(".py")]
        for name in dotted:  # a module of the service, then a class of it
            module, _, attribute = name.rpartition(".")
            target = importlib.import_module(f"oracle_service.{module}")
            assert hasattr(target, attribute), f"docs/design.md names {name}, which is not there"
        suite = [c for c in codes if c.endswith(".py")]
        assert len(suite) == 1 and (SUITES / suite[0]).exists(), codes
        protocol, *impls = (d.rsplit(".", 1)[1] for d in dotted)
        named[protocol] = impls
        assert suites_of(SUITES, {protocol: impls})[protocol] == suite, (protocol, suite)
    assert named == _names(PROTOCOLS), "the table and test_protocols.PROTOCOLS differ"


def implementations(protocols: Mapping[type, tuple[type, ...]]) -> dict[str, str]:
    """Each store implementation's class name and module -> the store's folder."""
    found: dict[str, str] = {}
    for impls in protocols.values():
        for impl in impls:
            folder = impl.__module__.split(".")[1]
            found[impl.__name__] = found[impl.__module__] = folder
    return found


def implementation_users(
    known: Mapping[str, Path], package: str, roots: Iterable[str], impls: Mapping[str, str]
) -> dict[str, set[str]]:
    """Modules of ``package`` outside a store's folder, other than ``roots``, that import a
    store's implementation (``impls``: its module, or its class by name) -> what they import
    of them."""
    roots = set(roots)
    found: dict[str, set[str]] = {}
    for module, path in known.items():
        if not module.startswith(package + ".") or module in roots:
            continue
        own = module.split(".")[1] if module.count(".") >= 1 else ""
        used = {
            name
            for name in imports(path, module, [package], at_import=False)
            if (store := impls.get(name) or impls.get(name.rsplit(".", 1)[-1])) and store != own
        }
        if used:
            found[module] = used
    return found


def test_outside_its_folder_only_the_composition_roots_name_a_stores_implementation() -> None:
    impls = implementations(PROTOCOLS)
    assert {"BudgetLedger", "oracle_service.teacher.redis", "LeasedJobs"} <= set(impls)
    found = implementation_users(MODULES, "oracle_service", COMPOSITION_ROOTS, impls)
    assert not found, (
        "these hold a store by its implementation, not its protocol (only "
        f"{sorted(COMPOSITION_ROOTS)} choose one): {found}"
    )


def test_a_store_held_by_its_implementation_is_found(tmp_path: Path) -> None:
    """The shape of issue 28's finding: deps and the LLM link typed with the SQLite ledger."""
    (tmp_path / "svc").mkdir()
    files = {
        "svc/__init__.py": "",
        "svc/budget/__init__.py": "from svc.budget.embedded import BudgetLedger\n",
        "svc/budget/protocol.py": (
            "from typing import Protocol\n\nclass Ledger(Protocol):\n"
            "    async def reserve(self) -> None: ...\n"
        ),
        "svc/budget/embedded.py": "class BudgetLedger:\n    async def reserve(self) -> None: ...\n",
        "svc/budget/redis.py": "class RedisLedger:\n    async def reserve(self) -> None: ...\n",
        "svc/http/__init__.py": "",
        "svc/http/deps.py": "from svc.budget import BudgetLedger\n",
        "svc/http/composition.py": "from svc.budget.redis import RedisLedger\n",
        "svc/links/__init__.py": "",
        "svc/links/llm.py": "from svc.budget.protocol import Ledger\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    known = modules(tmp_path, ["svc"])
    impls = {
        "BudgetLedger": "budget",
        "svc.budget.embedded": "budget",
        "RedisLedger": "budget",
        "svc.budget.redis": "budget",
    }
    assert implementation_users(known, "svc", ["svc.http.composition"], impls) == {
        "svc.http.deps": {"svc.budget.BudgetLedger"}
    }
