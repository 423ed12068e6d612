"""Redis away for a while: the replica says so once, and once when it is back (issue 27, item 6).

The teacher's queue looks at the shared budget every 0.2 s; with Redis killed each look was
logged with a full traceback. A real oracle process on a real redis-server, which is SIGKILLed,
left down for 3 s (15 looks) and started again on its port.
"""

from __future__ import annotations

import time

import httpx
import pytest

from tests.conftest import OracleProcess

pytestmark = [pytest.mark.slow, pytest.mark.integration]  # an oracle process on Redis

AWAY = "is unreachable"  # the store's line when it stops answering
BACK = "answers and takes writes again"


def test_redis_away_is_logged_once_and_its_return_once(redis_server, tmp_path) -> None:
    log = tmp_path / "oracle.log"
    env = {
        "ORACLE_STORE": redis_server.url,
        "ORACLE_CACHE_DIR": str(tmp_path / "cache"),
        "ORACLE_CHAIN": "cache,heuristic",
        "ORACLE_BUDGET_CALLS": "100",
    }
    server = OracleProcess(env, log).start()
    try:
        assert httpx.get(server.url + "/budget", timeout=10).status_code == 200
        redis_server.kill()
        time.sleep(3.0)
        down = httpx.get(server.url + "/budget", timeout=10)
        assert down.status_code == 503 and down.headers["Retry-After"], down.text
        redis_server.restart()
        deadline = time.monotonic() + 20
        while BACK not in log.read_text():
            assert time.monotonic() < deadline, log.read_text()[-3000:]
            httpx.get(server.url + "/budget", timeout=10)
            time.sleep(0.2)
        assert httpx.get(server.url + "/budget", timeout=10).status_code == 200
    finally:
        server.stop()
    text = log.read_text()
    lines = [line for line in text.splitlines() if " ERROR " in line or " WARNING " in line]
    assert "Traceback" not in text, text[-3000:]
    assert len(lines) == 2 and AWAY in lines[0] and BACK in lines[1], lines
