"""The oracle stops in the middle of a training run and comes back (issue 7): training goes on,
the missed steps are counted, nothing crashes, and shaping resumes once the oracle is back."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT, OracleProcess

pytestmark = [
    pytest.mark.slow,
    pytest.mark.integration,
]  # an oracle process restarted under training


def read_progress(run) -> dict:
    try:
        return json.loads((run / "progress.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


@pytest.mark.timeout(900)  # two oracle starts (up to 120 s each), the trainer's bounds
def test_training_rides_out_an_oracle_restart(tmp_path):
    cache = tmp_path / "cache"
    oracle = OracleProcess({"ORACLE_CACHE_DIR": str(cache)}, tmp_path / "oracle-1.log").start()
    run = tmp_path / "run"
    # In SB3's order (--no-overlap: no env subprocess to start; the overlap is not tested here).
    # A miss waits out --oracle-timeout: 0.5 s a step while the oracle is down, so that its
    # restart, slow on a loaded box, leaves most of the 400 steps for the shaping to resume in.
    # progress.json every 0.5 s: the oracle is killed soon after its 50th answer.
    trainer = subprocess.Popen(
        [
            sys.executable, "-m", "trainer.train", "--shaping", "oracle", "--timesteps", "400",
            "--duration", "6", "--net-arch", "8", "--learning-starts", "20",
            "--buffer-size", "500", "--no-progress", "--out", str(run), "--no-overlap",
            "--progress-every", "0.5", "--oracle-url", oracle.url, "--oracle-timeout", "0.5",
        ],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 300  # the trainer's start: minutes on a loaded box
        while read_progress(run).get("oracle_asked", 0) < 50:
            assert trainer.poll() is None, trainer.communicate()[0][-3000:]
            assert time.monotonic() < deadline
            time.sleep(0.1)
        oracle.stop(sig="kill")  # the oracle dies mid-run
        down = time.monotonic()
        # The trainer keeps stepping meanwhile: at least 3 s, and until its progress file
        # (written every 0.5 s) shows the misses.
        while time.monotonic() - down < 3.0 or read_progress(run).get("oracle_missed", 0) == 0:
            assert trainer.poll() is None, trainer.communicate()[0][-3000:]
            assert time.monotonic() - down < 60, "no miss counted with the oracle down"
            time.sleep(0.1)
        at_restart = read_progress(run)
        # The same port and cache: the oracle is back.
        back = OracleProcess(
            {"ORACLE_CACHE_DIR": str(cache)}, tmp_path / "oracle-2.log", port=oracle.port
        )
        back.start()
        try:
            output, _ = trainer.communicate(timeout=240)
        finally:
            back.stop()
    finally:
        if trainer.poll() is None:
            trainer.kill()
            trainer.wait()
        oracle.stop(sig="kill")  # where the test failed before it killed the oracle
    assert trainer.returncode == 0, output[-3000:]
    final = read_progress(run)
    assert final["timesteps"] == 400
    assert at_restart["oracle_missed"] > 0  # the steps without the oracle were counted
    assert final["oracle_asked"] > at_restart["oracle_asked"]  # shaping resumed after restart
    assert final["oracle_asked"] + final["oracle_missed"] >= 400
    assert (run / "model.zip").exists()
