"""benchmarks.recommend_throughput's comparison of checkouts (``--tree``): what it refuses, and
the server CPU it reads from /proc. The load itself needs wrk and minutes: it is run by hand
(BENCHMARKS.md), never timed in a test."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from benchmarks import recommend_throughput as bench

ROOT = Path(__file__).resolve().parent.parent


def test_a_tree_without_the_service_is_refused_by_name(tmp_path):
    with pytest.raises(SystemExit, match=f"--tree {tmp_path}: no oracle_service/__main__.py"):
        bench.main(["--tree", str(tmp_path)])


def test_a_checkout_named_twice_is_refused(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--tree", str(ROOT), "--tree", f"{ROOT}/"])
    assert "a checkout is named twice" in capsys.readouterr().err


def test_rounds_below_one_are_refused(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--rounds", "0"])
    assert "--rounds and --duration must be at least 1" in capsys.readouterr().err


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="no /proc")
def test_cpu_seconds_counts_what_a_process_spent():
    before = bench.cpu_seconds(os.getpid())
    end = time.process_time() + 0.3
    while time.process_time() < end:
        pass
    after = bench.cpu_seconds(os.getpid())
    assert before is not None and after is not None
    assert 0.2 <= after - before <= 5.0  # clock ticks of 10 ms: 0.3 s of work reads 0.2-0.4 s
    assert bench.cpu_seconds(2**22 + 12345) is None  # no such process


def test_ratios_pair_rounds_and_refuse_unequal_lists():
    assert bench.ratios([2.0, 3.0], [4.0, 3.0]) == [0.5, 1.0]
    with pytest.raises(ValueError):
        bench.ratios([1.0], [1.0, 2.0])
