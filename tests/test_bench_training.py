"""The training-throughput benchmark's method: interleaved slices and paired ratios."""

from __future__ import annotations

import json
import sys
import textwrap
import time
from pathlib import Path

import pytest

from benchmarks.training_throughput import interleaved, paired_ratios

# A stand-in for trainer.train: "steps" of a fixed wall duration, progress.json rewritten after
# every step the way the trainer writes it (atomically), then done.
FAKE_TRAINER = textwrap.dedent(
    """
    import json, sys, time
    from pathlib import Path
    out, steps, step_s = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    out.mkdir(parents=True, exist_ok=True)
    def write(n, done):
        tmp = out / "progress.json.tmp"
        tmp.write_text(json.dumps({"timesteps": n, "done": done}))
        tmp.replace(out / "progress.json")
    for n in range(1, steps + 1):
        end = time.monotonic() + step_s
        while time.monotonic() < end:  # busy, like an env step
            pass
        write(n, False)
    write(steps, True)
    """
)


@pytest.mark.slow  # two timed processes
@pytest.mark.serial
def test_interleaved_rates_count_only_each_runs_own_running_time(tmp_path: Path) -> None:
    script = tmp_path / "fake_trainer.py"
    script.write_text(FAKE_TRAINER)
    outs = {"fast": tmp_path / "fast", "slow": tmp_path / "slow"}
    commands = {
        "fast": [sys.executable, str(script), str(outs["fast"]), "300", "0.01"],  # 100 steps/s
        "slow": [sys.executable, str(script), str(outs["slow"]), "150", "0.02"],  # 50 steps/s
    }
    start = time.perf_counter()
    rates = interleaved(commands, outs, slice_s=0.25, min_steps=10)
    wall = time.perf_counter() - start
    # Never together: the wall time is about the sum of both runs (3 s each), not the longer.
    assert wall > 5.0
    # Stopped time is not counted: each rate is its own, although each run waited half the time
    # (counting it would give about half: 50 and 25). The sleeps overrun on a busy box, so the
    # bounds allow a slower run (73.8 for "fast" was seen with four processes on two cores).
    assert 65 < rates["fast"] < 120
    assert 32 < rates["slow"] < 60
    for out in outs.values():
        assert json.loads((out / "progress.json").read_text())["done"] is True


@pytest.mark.slow  # Python processes
def test_a_failing_run_is_named_with_its_error(tmp_path: Path) -> None:
    outs = {"ok": tmp_path / "ok", "bad": tmp_path / "bad"}
    script = tmp_path / "fake_trainer.py"
    script.write_text(FAKE_TRAINER)
    commands = {
        "ok": [sys.executable, str(script), str(outs["ok"]), "100", "0.01"],
        "bad": [sys.executable, "-c", "import sys; sys.exit('no oracle at that URL')"],
    }
    with pytest.raises(RuntimeError, match=r"^bad exited with 1:") as raised:
        interleaved(commands, outs, slice_s=0.2, min_steps=5)
    assert "no oracle at that URL" in str(raised.value)  # its stderr, to see why


def test_paired_ratios_are_per_round_with_their_median() -> None:
    rates = {
        "shaped, 1 env": [30.0, 40.0, 20.0],
        "unshaped, 1 env": [30.0, 50.0, 40.0],
    }
    out = paired_ratios(rates)
    assert out["shaped_over_unshaped_1env_by_round"] == [1.0, 0.8, 0.5]
    assert out["shaped_over_unshaped_1env"] == 0.8  # the median of the rounds' ratios
    assert out["shaped_over_unshaped_1env_best"] == 0.8  # 40 / 50
    assert out["two_envs_over_one_unshaped"] is None  # that configuration did not run
