"""SIGKILL during a burst of /recommend calls (issue 7): after a restart the cache and the ledger
are intact — what was answered is served from the cache, never asked (or paid) again."""

from __future__ import annotations

import threading
import time

import httpx
import pytest

from fakes import FakeAnthropic
from tests.conftest import distinct_observations
from tests.helpers.llm import DECIDE, claude_env, fake_cost
from tests.helpers.waits import wait_for

pytestmark = pytest.mark.integration


def test_sigkill_mid_burst_keeps_cache_and_ledger(oracle_server):
    items = distinct_observations(48)
    answered: dict[int, dict] = {}
    with FakeAnthropic(answer=DECIDE, latency=0.1) as fake:
        env = claude_env(fake, ORACLE_LLM_CONCURRENCY="4")
        first = oracle_server(**env)

        def ask(i: int) -> None:
            try:
                r = httpx.post(first.url + "/recommend", json=items[i], timeout=30)
            except httpx.TransportError:
                return  # cut off by the kill
            if r.status_code == 200:
                answered[i] = r.json()

        threads = [threading.Thread(target=ask, args=(i,)) for i in range(len(items))]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 30
        while fake.ok_calls < 12:  # mid-burst: some answered, most still waiting
            assert time.monotonic() < deadline
            time.sleep(0.01)
        first.stop(sig="kill")
        for t in threads:
            t.join()
        # The calls the dead process left on the fake finish there (answered or abandoned).
        wait_for(lambda: fake.in_flight == 0, what="the fake's calls ended", timeout=30)
        assert 0 < len(answered) < len(items)

        second = oracle_server(**env)  # same cache directory
        budget = httpx.get(second.url + "/budget").json()
        # The ledger: every call the first process settled is there; calls cut off by the kill
        # are released as uncertain (never counted as free), none is still reserved.
        assert budget["reserved_usd"] == 0 and budget["reserved_calls"] == 0
        assert budget["calls"] >= sum(1 for a in answered.values() if a["source"] == "claude")
        # At most the provider's count, plus the calls that were reserved (a slot held, the
        # request on its way) when the kill came: those count as maybe sent.
        assert budget["calls"] <= fake.calls + 4  # 4 = ORACLE_LLM_CONCURRENCY
        # What the provider billed is covered: settled spend, plus the worst case of the calls
        # the kill cut off (counted as uncertain, never as free).
        billed = fake_cost(fake)
        assert budget["spent_usd"] <= billed + 1e-12
        assert billed <= budget["spent_usd"] + budget["uncertain_usd"] + 1e-12
        # The cache: everything answered before the kill comes back from it, unpaid.
        calls = fake.calls
        for i, first_answer in answered.items():
            again = httpx.post(second.url + "/recommend", json=items[i]).json()
            assert again["source"] == "cache" and again["action"] == first_answer["action"]
        assert fake.calls == calls
        # And the rest is answered normally by the restarted service.
        rest = [i for i in range(len(items)) if i not in answered]
        for i in rest:
            assert (
                httpx.post(second.url + "/recommend", json=items[i], timeout=30).status_code == 200
            )
