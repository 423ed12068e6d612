"""The budget ledger: reserve / settle, limits, persistence, and atomicity across processes."""

from __future__ import annotations

import multiprocessing
import subprocess
import sys

import pytest

from oracle_service.budget import BudgetLedger, Price, Usage
from oracle_service.pricing import DEFAULT_PRICES, parse_prices, price_for
from tests.conftest import ROOT


def test_reserve_settle_and_state(tmp_path):
    ledger = BudgetLedger(tmp_path, limit_usd=1.0, limit_calls=3)
    r = ledger.reserve(0.4)
    s = ledger.state()
    assert (s.reserved_usd, s.reserved_calls, s.remaining_usd, s.remaining_calls) == (
        pytest.approx(0.4),
        1,
        pytest.approx(0.6),
        2,
    )
    ledger.settle(r, 0.1, Usage(100, 20, 5, 7))
    s = ledger.state()
    assert s.spent_usd == pytest.approx(0.1) and s.reserved_usd == 0 and s.calls == 1
    assert s.usage == Usage(100, 20, 5, 7)


def test_call_limit_refuses_and_counts(tmp_path):
    ledger = BudgetLedger(tmp_path, limit_calls=2)
    a, b = ledger.reserve(0.0), ledger.reserve(0.0)
    assert a and b
    assert ledger.reserve(0.0) is None  # both slots reserved
    ledger.settle(a, 0.0)
    assert ledger.reserve(0.0) is None  # a used one, b still reserved
    ledger.release(b)
    c = ledger.reserve(0.0)
    assert c is not None
    assert ledger.state().refused == 2


def test_usd_limit_includes_uncertain_spend(tmp_path):
    ledger = BudgetLedger(tmp_path, limit_usd=1.0)
    r = ledger.reserve(0.7)
    ledger.settle(r, 0.0, uncertain=True)  # timed out: maybe billed
    s = ledger.state()
    assert s.spent_usd == 0 and s.uncertain_usd == pytest.approx(0.7)
    assert ledger.reserve(0.4) is None
    assert ledger.reserve(0.3) is not None


def test_limits_persist_and_admin_changes_survive_restart(tmp_path):
    ledger = BudgetLedger(tmp_path, limit_usd=5.0)
    ledger.settle(ledger.reserve(1.0), 0.25)
    ledger.update(limit_usd=10.0)
    ledger.close()
    again = BudgetLedger(tmp_path, limit_usd=5.0)  # same environment as before
    s = again.state()
    assert s.limit_usd == 10.0 and s.spent_usd == pytest.approx(0.25)
    again.close()
    changed = BudgetLedger(tmp_path, limit_usd=7.0)  # the operator changed the environment
    assert changed.state().limit_usd == 7.0
    reset = changed.update(reset=True, limit_calls=None)
    assert reset.spent_usd == 0 and reset.calls == 0 and reset.limit_usd == 7.0


def test_reservations_of_dead_processes_become_uncertain(tmp_path):
    code = (
        "import os, sys\n"
        "from oracle_service.budget import BudgetLedger\n"
        f"ledger = BudgetLedger({str(tmp_path)!r}, limit_calls=5)\n"
        "ledger.reserve(0.25); ledger.reserve(0.5)\n"
        "os._exit(0)  # dies holding two reservations, maybe with both requests sent\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)
    ledger = BudgetLedger(tmp_path, limit_calls=5)
    state = ledger.state()
    assert state.reserved_calls == 0 and state.reserved_usd == 0
    # Not free: the worst cases stay counted, as for a call that timed out.
    assert state.uncertain_usd == 0.75 and state.spent_usd == 0
    assert state.calls == 2 and state.remaining_calls == 3


def _hammer(directory: str, tries: int, queue) -> None:
    ledger = BudgetLedger(directory, limit_usd=1.0, limit_calls=50)
    won = 0
    for _ in range(tries):
        r = ledger.reserve(0.03)
        if r is not None:
            ledger.settle(r, 0.02, Usage(1, 1))
            won += 1
    queue.put(won)


def test_processes_sharing_a_directory_never_pass_the_limit(tmp_path):
    BudgetLedger(tmp_path, limit_usd=1.0, limit_calls=50).close()
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_hammer, args=(str(tmp_path), 40, queue)) for _ in range(4)]
    for p in procs:
        p.start()
    won = sum(queue.get(timeout=60) for _ in procs)
    for p in procs:
        p.join(timeout=60)
    s = BudgetLedger(tmp_path, limit_usd=1.0, limit_calls=50).state()
    assert won == s.calls
    assert s.calls <= 50
    assert s.spent_usd <= 1.0 + 1e-9
    # Every settled call reserved 0.03 but cost 0.02: the USD limit admits up to 49 calls at the
    # end (0.98 spent + 0.03 > 1.0 would be refused), the call limit 50.
    assert s.calls >= 45 and s.spent_usd == pytest.approx(0.02 * s.calls)


def test_prices():
    sonnet = price_for("claude-sonnet-4-5")
    assert sonnet == DEFAULT_PRICES["claude-sonnet"]
    assert sonnet.cost(Usage(1_000_000, 0, 0, 0)) == pytest.approx(3.0)
    assert sonnet.cost(Usage(0, 1_000_000, 1_000_000, 1_000_000)) == pytest.approx(15 + 3.75 + 0.3)
    # The worst case bounds any real cost of the same request.
    text_bytes, max_tokens = 4000, 300
    worst = sonnet.worst_case(text_bytes, max_tokens)
    assert worst >= sonnet.cost(Usage(0, max_tokens, text_bytes, 0))
    assert price_for("phi3") == Price(0, 0, 0, 0)
    custom = parse_prices({"llama-3": {"input": 0.05, "output": 0.08}})
    assert price_for("llama-3.1-8b", custom).input == 0.05
    with pytest.raises(ValueError, match="'input' and 'output'"):
        parse_prices({"x": {"input": 1}})
    with pytest.raises(ValueError, match="negative"):
        parse_prices({"x": {"input": -1, "output": 1}})
