"""The store protocols themselves: each implementation has every member of its protocol, the
I/O ones ``async`` as declared, by composition (neither implementation derives from the other),
no ``Any`` in a protocol's signatures, and no ``type: ignore`` in the store packages."""

from __future__ import annotations

import inspect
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
