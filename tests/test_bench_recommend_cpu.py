"""``benchmarks.recommend_cpu``: CPU per cached ``/recommend`` in process, a tiny run of two
checkouts (this one twice) on each event loop, every answer checked to come from the cache; and
one of a checkout of issue 28's baseline (f024cc8), whose app is ``oracle_service.app``."""

from __future__ import annotations

import io
import json
import subprocess
import tarfile

import pytest

from benchmarks import recommend_cpu
from tests.conftest import ROOT

pytestmark = pytest.mark.slow  # a worker process per checkout


@pytest.mark.parametrize("loop", ["asyncio", "uvloop"])
def test_two_checkouts_are_measured_in_turn_on_the_loop_asked_for(loop, tmp_path, capsys):
    if loop == "uvloop":
        pytest.importorskip("uvloop")
    out = tmp_path / "cpu.json"
    argv = ["--tree", str(ROOT), "--tree", str(ROOT), "--rounds", "3", "--reps", "1"]
    assert recommend_cpu.main([*argv, "--bodies", "4", "--loop", loop, "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["loop"] == loop and report["rounds"] == 3 and report["requests_per_round"] == 4
    first, second = report["trees"]
    for entry in (first, second):
        assert entry["oracle_service"] == str(ROOT / "oracle_service")
        assert len(entry["by_round"]) == 3 and all(v > 0 for v in entry["by_round"])
        assert entry["cpu_us_per_request"] == pytest.approx(sorted(entry["by_round"])[1], abs=0.01)
    assert first["vs_first_us"] == 0.0
    assert f"{loop} loop" in capsys.readouterr().out


BASELINE = "f024cc8"  # issue 28's baseline: oracle_service/app.py, before the HTTP layer's folder


def test_a_checkout_of_a_commit_before_the_http_folder_is_measured(tmp_path, capsys):
    old = tmp_path / BASELINE
    old.mkdir()
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", BASELINE, "oracle_service"], capture_output=True
    )
    if archive.returncode != 0:
        pytest.skip(f"{BASELINE} is not in this clone's history: {archive.stderr[:200]!r}")
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(old, filter="data")
    assert not (old / "oracle_service" / "http").exists()
    out = tmp_path / "cpu.json"
    argv = ["--tree", str(old), "--rounds", "1", "--reps", "1", "--bodies", "2"]
    assert recommend_cpu.main([*argv, "--json", str(out)]) == 0
    (entry,) = json.loads(out.read_text())["trees"]
    assert entry["oracle_service"] == str(old / "oracle_service")
    assert entry["cpu_us_per_request"] > 0
    assert f"{old}: oracle_service from {old / 'oracle_service'}" in capsys.readouterr().err
