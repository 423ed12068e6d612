"""The store protocols themselves: each implementation has every member of its protocol, the
I/O ones ``async`` as declared, by composition (neither implementation derives from the other),
no ``Any`` in a protocol's signatures, no ``type: ignore`` in the store packages, and mypy's
``--strict`` on them (``make lint`` runs mypy with pyproject.toml's configuration)."""

from __future__ import annotations

import inspect
import tomllib
import typing
from pathlib import Path

import pytest

from oracle_service.budget import BudgetLedger, Ledger
from oracle_service.budget.redis import RedisBudgetLedger
from oracle_service.cache import AnswerStore, DiskAnswers
from oracle_service.cache.redis import SharedAnswers
from oracle_service.chain_config import ChainConfigStore, LocalChainConfig
from oracle_service.chain_config.redis import SharedChain
from oracle_service.jobs import JobStore, OwnJobs, Schedule, SqliteJobStore
from oracle_service.jobs.leases import LeasedJobs
from oracle_service.jobs.redis import RedisJobStore
from oracle_service.teacher import LocalTeacherQueue, TeacherQueue
from oracle_service.teacher.redis import SharedTeacherQueue

ROOT = Path(__file__).resolve().parents[3]

#: protocol -> its implementations (embedded first)
PROTOCOLS: dict[type, tuple[type, ...]] = {
    Ledger: (BudgetLedger, RedisBudgetLedger),
    AnswerStore: (DiskAnswers, SharedAnswers),
    TeacherQueue: (LocalTeacherQueue, SharedTeacherQueue),
    ChainConfigStore: (LocalChainConfig, SharedChain),
    JobStore: (SqliteJobStore, RedisJobStore),
    Schedule: (OwnJobs, LeasedJobs),
}
#: the packages whose modules are held to mypy's strict flags (pyproject.toml)
STORE_PACKAGES = (
    "oracle_service/budget",
    "oracle_service/cache",
    "oracle_service/chain_config",
    "oracle_service/jobs",
    "oracle_service/store",
    "oracle_service/teacher",
)


def _members(protocol: type) -> dict[str, object]:
    return {
        name: value
        for name, value in vars(protocol).items()
        if not name.startswith("_") and callable(value)
    }


@pytest.mark.parametrize("protocol", list(PROTOCOLS), ids=lambda p: p.__name__)
def test_each_implementation_satisfies_its_protocol_by_composition(protocol: type) -> None:
    implementations = PROTOCOLS[protocol]
    for impl in implementations:
        others = [other for other in implementations if other is not impl]
        assert not any(issubclass(impl, other) for other in others), impl
        for name, member in _members(protocol).items():
            got = getattr(impl, name, None)
            assert got is not None, f"{impl.__name__} lacks {name}"
            if inspect.iscoroutinefunction(member):
                assert inspect.iscoroutinefunction(got), f"{impl.__name__}.{name} is not async"
            wanted = list(inspect.signature(member).parameters)
            assert list(inspect.signature(got).parameters) == wanted, (impl.__name__, name)
        attributes = list(typing.get_type_hints(protocol))
        attributes += [n for n, v in vars(protocol).items() if isinstance(v, property)]
        for name in attributes:  # set in __init__, or a class attribute or property
            assert name in dir(impl) or name in impl.__init__.__code__.co_names, (impl, name)


@pytest.mark.parametrize("protocol", list(PROTOCOLS), ids=lambda p: p.__name__)
def test_no_any_in_a_protocols_signatures(protocol: type) -> None:
    hints = [typing.get_type_hints(protocol)]
    hints += [typing.get_type_hints(member) for member in _members(protocol).values()]
    hints += [
        typing.get_type_hints(v.fget) for v in vars(protocol).values() if isinstance(v, property)
    ]
    for hint in hints:
        for name, annotation in hint.items():
            assert "Any" not in repr(annotation), (protocol.__name__, name, annotation)


def test_no_type_ignore_in_the_store_packages() -> None:
    found = [
        f"{path.relative_to(ROOT)}:{n}"
        for package in STORE_PACKAGES
        for path in sorted((ROOT / package).rglob("*.py"))
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if "type: ignore" in line
    ]
    assert not found, found


#: What ``mypy --strict`` turns on (mypy 1.10 to 2.x): the flags a module's section may set, and
#: those mypy takes only from its global section.
STRICT_PER_MODULE = (
    "disallow_any_generics",
    "disallow_subclassing_any",
    "disallow_untyped_calls",
    "disallow_untyped_defs",
    "disallow_incomplete_defs",
    "check_untyped_defs",
    "disallow_untyped_decorators",
    "warn_return_any",
    "no_implicit_reexport",
    "strict_equality",
    "extra_checks",
)
STRICT_GLOBAL = ("warn_unused_ignores", "warn_redundant_casts")


def strict_gaps(mypy: dict[str, typing.Any], packages: tuple[str, ...]) -> list[str]:
    """What keeps ``packages`` (folders) from mypy's --strict in a ``[tool.mypy]`` table: each
    package or its modules left out of every override that sets all the strict flags, each
    global flag not set, each package mypy does not check."""
    gaps = [
        f"[tool.mypy] {flag} is not true" for flag in STRICT_GLOBAL if mypy.get(flag) is not True
    ]
    strict: set[str] = set()
    for override in mypy.get("overrides", []):
        modules = override.get("module", [])
        if all(override.get(flag) is True for flag in STRICT_PER_MODULE):
            strict.update([modules] if isinstance(modules, str) else modules)
    checked = mypy.get("packages", [])
    for folder in packages:
        name = folder.replace("/", ".")
        gaps += [
            f"{m} is not under every strict flag" for m in (name, f"{name}.*") if m not in strict
        ]
        if not any(name == p or name.startswith(p + ".") for p in checked):
            gaps.append(f"{name} is not in [tool.mypy] packages")
    return gaps


def test_mypy_is_strict_on_the_store_packages() -> None:
    mypy = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]
    assert strict_gaps(mypy, STORE_PACKAGES) == []
    # The check itself: a flag dropped from the override, a package left out, a global unset.
    loose = {**mypy, "warn_redundant_casts": False}
    loose["overrides"] = [
        {**o, "module": [m for m in o["module"] if not m.startswith("oracle_service.teacher")]}
        for o in mypy["overrides"]
    ]
    assert strict_gaps(loose, ("oracle_service/budget", "oracle_service/teacher")) == [
        "[tool.mypy] warn_redundant_casts is not true",
        "oracle_service.teacher is not under every strict flag",
        "oracle_service.teacher.* is not under every strict flag",
    ]
    one_less = {**mypy, "overrides": [{**o, "extra_checks": False} for o in mypy["overrides"]]}
    assert "oracle_service.budget is not under every strict flag" in strict_gaps(
        one_less, ("oracle_service/budget",)
    )
