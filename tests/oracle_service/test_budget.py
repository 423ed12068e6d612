"""The embedded budget ledger's own rules (a killed process's reservations, by its lock file) and
the price table; the ledger's contract, shared with the Redis one, is
``tests/oracle_service/contracts/test_ledger.py``."""

from __future__ import annotations

import asyncio
import subprocess
import sys

import pytest

from oracle_service.budget import BudgetLedger, Price, Usage
from oracle_service.budget.pricing import DEFAULT_PRICES, parse_prices, price_for
from tests.conftest import ROOT


@pytest.mark.slow  # a process
def test_reservations_of_dead_processes_become_uncertain(tmp_path):
    code = (
        "import asyncio, os\n"
        "from oracle_service.budget import BudgetLedger\n"
        f"ledger = BudgetLedger({str(tmp_path)!r}, limit_calls=5)\n"
        "asyncio.run(ledger.reserve(0.25)); asyncio.run(ledger.reserve(0.5))\n"
        "os._exit(0)  # dies holding two reservations, maybe with both requests sent\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)
    ledger = BudgetLedger(tmp_path, limit_calls=5)
    state = asyncio.run(ledger.state())
    assert state.reserved_calls == 0 and state.reserved_usd == 0
    # Not free: the worst cases stay counted, as for a call that timed out.
    assert state.uncertain_usd == 0.75 and state.spent_usd == 0
    assert state.calls == 2 and state.remaining_calls == 3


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
