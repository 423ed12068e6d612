"""A killed oracle's reservations, found by its successor with the same process id (issue 27).

In a container the oracle is PID 1 after every restart. Each oracle here runs as PID 1 of a PID
namespace of its own (``unshare --pid --fork --mount-proc``, as in the image), is SIGKILLed
with eight LLM calls on their way to a fake that takes 5 s to answer, and is started again the
same way: PID 1 again, on the same cache directory (or the same Redis). The ledger must then
hold nothing reserved and count the eight calls the provider received (as uncertain spend, the
rule for a dead process's reservations: each may have been billed).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import httpx
import pytest

from fakes import FakeAnthropic
from tests.conftest import OracleProcess, distinct_observations
from tests.helpers.llm import DECIDE, claude_env

pytestmark = [pytest.mark.slow, pytest.mark.integration]  # oracles in a PID namespace, on Redis

# --kill-child: the oracle dies with its launcher, so stopping the launcher stops the oracle.
UNSHARE = ("unshare", "--pid", "--fork", "--mount-proc", "--kill-child")
CALLS = 8


def _need_pid_namespaces() -> None:
    if shutil.which("unshare") is None:
        pytest.skip("unshare (util-linux) is not installed")
    tried = subprocess.run([*UNSHARE, "true"], capture_output=True, text=True, timeout=30)
    if tried.returncode != 0:
        pytest.skip(
            "cannot make a PID namespace here (needs root, or unprivileged user namespaces): "
            + tried.stderr.strip()
        )


def _oracle_pid(server: OracleProcess) -> int:
    """The oracle's pid on this host (the launcher's one child), checked to be PID 1 inside."""
    assert server.proc is not None
    launcher = server.proc.pid
    (child,) = Path(f"/proc/{launcher}/task/{launcher}/children").read_text().split()
    status = Path(f"/proc/{child}/status").read_text().splitlines()
    nspid = next(line for line in status if line.startswith("NSpid:")).split()
    assert nspid[-1] == "1", f"the oracle is not PID 1 in its namespace: {nspid}"
    return int(child)


@pytest.mark.parametrize("store", ["files", "redis"])
def test_a_killed_pid_1s_reservations_are_settled_by_the_next_pid_1(
    store: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    _need_pid_namespaces()
    with FakeAnthropic(answer=DECIDE, latency=5.0) as fake:
        env = claude_env(
            fake,
            ORACLE_CACHE_DIR=str(tmp_path / "cache"),
            ORACLE_LLM_CONCURRENCY=str(CALLS),
            ORACLE_BUDGET_CALLS="100",
        )
        if store == "redis":
            env["ORACLE_STORE"] = request.getfixturevalue("redis_server").url
            env["ORACLE_STORE_HEARTBEAT_S"] = "1"
        first = OracleProcess(env, tmp_path / "first.log", UNSHARE)
        second = OracleProcess(env, tmp_path / "second.log", UNSHARE)
        try:
            first.start()
            first_pid = _oracle_pid(first)

            def ask(body: dict) -> None:
                try:
                    httpx.post(first.url + "/recommend", json=body, timeout=30)
                except httpx.TransportError:
                    pass  # cut off by the kill

            threads = [
                threading.Thread(target=ask, args=(body,)) for body in distinct_observations(CALLS)
            ]
            for t in threads:
                t.start()
            deadline = time.monotonic() + 20
            while fake.calls < CALLS:
                assert time.monotonic() < deadline, f"the fake received {fake.calls} calls"
                time.sleep(0.02)
            assert fake.ok_calls == 0  # all eight still "thinking"
            os.kill(first_pid, signal.SIGKILL)
            assert first.proc is not None
            first.proc.wait(10)  # the launcher ends with its child
            for t in threads:
                t.join()

            second.start()
            _oracle_pid(second)  # PID 1 again
            deadline = time.monotonic() + 15  # a dead replica is found after its heartbeat
            while True:
                budget = httpx.get(second.url + "/budget", timeout=10).json()
                if budget["reserved_calls"] == 0 or time.monotonic() > deadline:
                    break
                time.sleep(0.2)
            assert budget["reserved_calls"] == 0 and budget["reserved_usd"] == 0, budget
            # The ledger equals the provider's count; the eight may have been billed: their
            # worst case is uncertain spend, none counted as spent or as free.
            assert budget["calls"] == fake.calls == CALLS, budget
            assert budget["spent_usd"] == 0 and budget["uncertain_usd"] > 0, budget
            assert budget["remaining_calls"] == 100 - CALLS
        finally:  # unshare ignores SIGTERM; killed, it takes its child (the oracle) with it
            first.stop(sig="kill")
            second.stop(sig="kill")
