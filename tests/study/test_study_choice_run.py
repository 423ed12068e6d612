"""A study with a ``[choice]`` and ``[references]`` end to end (``tests/study/choice.toml``):
two tiny arms screened on one seed each, validated, the better one chosen, confirmed on a seed
more and tested beside a copy of a committed thesis run; run again, nothing is redone; with its
``[choice]`` changed it is refused."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a whole study in its own process

ROOT = Path(__file__).resolve().parents[1].parent
STUDY = ROOT / "tests" / "study" / "choice.toml"
COMMITTED = ROOT / "results" / "models" / "thesis" / "highway-rl-s0"


def _study(out: Path, *overrides: str, phase: str = "all") -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "trainer.study", str(STUDY), "--out", str(out), "--parallel",
           "2", "--refresh", "5", "--phase", phase,
           *(a for o in overrides for a in ("--set", o))]  # fmt: skip
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)


@pytest.mark.timeout(900)
def test_a_study_screens_chooses_confirms_and_tests_beside_committed_runs(tmp_path):
    reference = tmp_path / "committed" / "highway-rl-s0"
    shutil.copytree(COMMITTED, reference)
    same = [
        f"references.'rl (thesis)'.runs=['{reference}']",
        # The test's budget: no shield (tests/study/test_study_arms.py runs it) and no DiLu
        # episodes (test_study_choice.py reports them); two training-setting episodes a run.
        "evaluation.shield=false",
        "env.highway.evaluate={train = 2, dilu = 0}",
        "train.overlap=false",  # no env subprocess beside each shaped trainer
        "env.highway.config={vehicles_count = 5, duration = 20}",  # cheap steps: 5 others, 20 s
    ]
    out = tmp_path / "study"
    done = _study(out, *same)
    output = done.stdout + done.stderr
    assert done.returncode == 0, output[-3000:]
    for phase in ("train", "validate", "choose", "confirm", "evaluate"):
        assert f"== choice: {phase} (" in output
    choice = json.loads((out / "choice.json").read_text())
    chosen = choice["chosen"]
    assert chosen in ("rl+placebo", "rl+llm") and set(choice["scores"]) == {"rl+placebo", "rl+llm"}
    assert choice["declared"]["confirm_seeds"] == [1]
    confirmation = out / "runs" / f"highway-{chosen.replace('+', '-')}-s1"
    config = json.loads((confirmation / "config.json").read_text())
    assert (config["seed"], config["arm"], config["timesteps"]) == (1, chosen, 100)

    with (out / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    validation = {(r["arm"], r["seed"]) for r in rows if r["setting"] == "val-train"}
    assert validation == {("rl+placebo", "0"), ("rl+llm", "0"), ("llm", "")}
    assert {int(r["episode_seed"]) for r in rows if r["setting"] == "val-train"} == {
        1_300_000, 1_300_001
    }  # fmt: skip
    tested = {(r["setting"], r["arm"], r["seed"]) for r in rows if r["setting"] != "val-train"}
    assert tested == {
        ("train", arm, seed)
        for arm, seed in ((chosen, "0"), (chosen, "1"), ("rl (thesis)", "0"), ("llm", ""))
    }
    assert all(r["success_at_speed"] in ("0", "1") for r in rows)

    report = (out / "report.md").read_text()
    assert f"- chosen: **{chosen}**" in report
    assert f"| {chosen} − rl (thesis) |" in report and "| paired |" in report
    assert "success at speed [0-1]" in report
    assert f"## Targets: the chosen arm, {chosen}, on the test episodes" in report
    assert "| success in the training setting | 97% |" in report
    assert "`rl (thesis)`: committed runs of another study" in report
    assert "trained before the fixes of issue 26 part 3" in report

    # Run again: nothing is trained, evaluated or chosen again.
    written = (out / "choice.json").read_text()
    model = (confirmation / "model.zip").stat().st_mtime_ns
    again = _study(out, *same)
    assert again.returncode == 0, (again.stdout + again.stderr)[-3000:]
    assert "all 3 training runs are done" in again.stderr
    assert "validations: 3 done" in again.stdout and "test evaluations: 4 done" in again.stdout
    assert (out / "choice.json").read_text() == written
    assert (confirmation / "model.zip").stat().st_mtime_ns == model

    # A [choice] changed after the choice: refused, nothing run.
    changed = _study(out, *same, "choice.episodes=3", phase="report")
    assert changed.returncode == 1
    assert "under another [choice]" in changed.stderr and "episodes" in changed.stderr
