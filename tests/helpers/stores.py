"""Both implementations of a store, for its contract suite (``tests/oracle_service/contracts/``).

Each suite runs every test on the embedded implementation and on the Redis one. It names its
embedded kind and says how to open a test's stores of a kind; :func:`both_implementations` makes
the fixture that yields them, once per kind::

    stores = both_implementations("sqlite", lambda kind, tmp, server: Stores(kind, tmp, server))

The test ids end ``[sqlite]`` and ``[redis]``. The Redis kind is ``slow`` and gets this test's own
real ``redis-server`` (the ``redis_server`` fixture of ``tests/conftest.py``); the embedded kind
gets ``None`` and starts no process, so it stays in the fast tier.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest

from tests.helpers.servers import RedisServer

#: the kind (and test id) of the Redis implementation
REDIS = "redis"

T = TypeVar("T")

__all__ = ["REDIS", "both_implementations"]


def both_implementations(
    embedded: str, make: Callable[[str, Path, RedisServer | None], T]
) -> Any:  # a pytest fixture definition: assign it to the fixture's name in the suite
    """A fixture parametrised over ``embedded`` and :data:`REDIS` that returns
    ``make(kind, tmp_path, server)``: ``server`` is a started redis-server for :data:`REDIS`,
    ``None`` for the embedded kind."""

    @pytest.fixture(params=[embedded, pytest.param(REDIS, marks=pytest.mark.slow)])
    def implementations(request: pytest.FixtureRequest, tmp_path: Path) -> T:
        server = request.getfixturevalue("redis_server") if request.param == REDIS else None
        return make(request.param, tmp_path, server)

    return implementations
