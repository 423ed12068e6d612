"""``benchmarks.surrogate_throughput_cpu``: CPU per observation of ``/recommend/batch`` in
process, a tiny run of two checkouts (this one twice), the surrogate tier beside the heuristic
chain, every surrogate answer checked to be the surrogate's."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks import surrogate_throughput_cpu
from tests.conftest import ROOT

pytestmark = pytest.mark.slow  # a worker process per checkout


def test_two_checkouts_are_measured_in_turn_on_both_chains(model_file: Path, tmp_path) -> None:
    out = tmp_path / "cpu.json"
    argv = ["--model", str(model_file), "--tree", str(ROOT), "--tree", str(ROOT)]
    argv += ["--batch", "16", "--batches", "2", "--rounds", "3", "--reps", "1", "--json", str(out)]
    assert surrogate_throughput_cpu.main(argv) == 0
    report = json.loads(out.read_text())
    assert report["rounds"] == 3 and report["observations_per_round"] == 32
    first, second = report["trees"]
    for entry in (first, second):
        assert entry["oracle_service"] == str(ROOT / "oracle_service")
        for chain in ("surrogate", "heuristic"):
            rounds = entry[chain]["by_round"]
            assert len(rounds) == 3 and all(v > 0 for v in rounds)
            assert entry[chain]["cpu_us_per_obs"] == pytest.approx(sorted(rounds)[1], abs=0.01)
        assert entry["surrogate_vs_heuristic"] > 0
    assert first["surrogate"]["vs_first"] == 1.0
