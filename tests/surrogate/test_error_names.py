"""No two packages of the project define or export an exception class of the same name.

The service's root is ``oracle_service.errors.OracleError``; the trainer's client errors are
``trainer.errors.OracleRequestFailed`` and its subclasses, which surrogate/ catches by that name.
"""

from __future__ import annotations

import ast
import builtins
from collections import defaultdict
from pathlib import Path

import trainer.client

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("oracle_service", "trainer", "surrogate", "macbf")


def _base_names(node: ast.ClassDef) -> set[str]:
    names = set()
    for base in node.bases:
        if isinstance(base, ast.Name):
            names.add(base.id)
        elif isinstance(base, ast.Attribute):
            names.add(base.attr)
    return names


def _is_builtin_exception(name: str) -> bool:
    value = getattr(builtins, name, None)
    return isinstance(value, type) and issubclass(value, BaseException)


def exception_names() -> dict[str, set[str]]:
    """``{class name: packages binding it at module level}``, for exception classes and
    module-level aliases of them (``Name = SomeError``)."""
    trees = [
        (package, ast.parse(path.read_text()))
        for package in PACKAGES
        for path in sorted((ROOT / package).rglob("*.py"))
    ]
    classes = [(p, n) for p, tree in trees for n in tree.body if isinstance(n, ast.ClassDef)]
    exceptions: set[str] = set()
    while True:  # a class is an exception if a base is one (to a fixpoint)
        found = {
            n.name
            for _, n in classes
            if any(_is_builtin_exception(b) or b in exceptions for b in _base_names(n))
        }
        if found <= exceptions:
            break
        exceptions |= found
    bound: dict[str, set[str]] = defaultdict(set)
    for package, node in classes:
        if node.name in exceptions:
            bound[node.name].add(package)
    for package, tree in trees:
        for node in tree.body:
            if (
                isinstance(node, ast.Assign)
                and isinstance(node.value, ast.Name)
                and node.value.id in exceptions
            ):
                for target in node.targets:
                    if isinstance(target, ast.Name):
                        bound[target.id].add(package)
    return bound


def test_the_scan_sees_each_package_tree() -> None:
    bound = exception_names()
    assert bound["OracleError"] == {"oracle_service"}
    assert bound["OracleRequestFailed"] == {"trainer"}
    assert bound["SurrogateError"] == {"surrogate"}


def test_no_exception_name_is_shared_between_packages() -> None:
    shared = {name: sorted(p) for name, p in exception_names().items() if len(p) > 1}
    assert shared == {}, f"exception names bound in several packages: {shared}"


def test_trainer_client_no_longer_exports_the_service_root_name() -> None:
    assert not hasattr(trainer.client, "OracleError")
