"""The Redis fixture itself: a real server that survives a SIGKILL with its writes."""

from __future__ import annotations

from oracle_service.store.connection import connect, key
from tests.helpers.servers import RedisServer


def test_redis_fixture_keeps_writes_across_a_sigkill(redis_server: RedisServer) -> None:
    client = connect(redis_server.url)
    client.set(key("probe"), b"1")
    assert client.get(key("probe")) == b"1"
    redis_server.kill()
    assert not redis_server.ping()
    redis_server.start()
    assert client.get(key("probe")) == b"1"  # appendfsync always: acknowledged means kept
    client.close()
