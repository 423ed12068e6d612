"""The whole study path on a tiny grid: ``python -m trainer.study studies/smoke.toml`` killed
(SIGKILL) in the middle of training, run again to the end, then evaluated and reported."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers.study import episode, write_evaluation
from trainer.study.report import write_report
from trainer.study.runner import Layout, _eval_command, check_same_config, evaluations
from trainer.study.spec import StudyError, load

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "studies" / "smoke.toml"
TOTAL, CHECKPOINT = 100, 50  # [steps] of every run, and between its checkpoints
DECISIONS = 20  # of a training episode at most (its duration, 20 s)
SMALL = [  # smaller than the file: the test's budget (one seed: three runs)
    "env.highway.seeds=[0]",
    # No env subprocess beside each shaped trainer: a process less per shaped run and start
    # (the overlap's kill and resume: tests/trainer/test_teaching_runs.py, test_train.py).
    "train.overlap=false",
    # Five other vehicles (not 20) and 20 s episodes in the training setting: its steps, the
    # runs' and their evaluations', cost under half as much (DiLu's setting is its preset's).
    "env.highway.config={vehicles_count = 5, duration = 20}",
    f"train.checkpoint_every={CHECKPOINT}",  # the kill: once the second run has its first
    f"env.highway.timesteps={TOTAL}",
    # The training setting only: DiLu's (its preset's 50 cars) cost 10 s of CPU an episode and
    # evaluation; what the study does with it is test_every_run_is_planned_in_dilus_setting_too.
    "env.highway.evaluate={train = 2, dilu = 0}",
    "surrogate.labels=200",
    "cost.samples=5",  # the prompt sizes the cost table prices on: any number will do here
]


def _study(out: Path, *extra: str, parallel: int = 2) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "trainer.study", str(SMOKE), "--out", str(out),
           "--parallel", str(parallel), "--refresh", "1"]  # fmt: skip
    for override in SMALL:
        cmd += ["--set", override]
    return subprocess.Popen(
        [*cmd, *extra], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def _wait_for(condition, proc: subprocess.Popen[str], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if proc.poll() is not None:
            raise AssertionError(f"the study ended early:\n{proc.stdout.read()[-3000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"timed out:\n{proc.stdout.read()[-3000:]}")
        time.sleep(0.2)


def _state(pid: int) -> str:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return "gone"
    return next(line.split()[1] for line in status.splitlines() if line.startswith("State"))


def _episode_steps(run: Path) -> int:
    total = 0
    for path in (run / "monitor").glob("*.monitor.csv"):
        with path.open() as f:
            next(f)  # the JSON comment line
            total += sum(int(row["l"]) for row in csv.DictReader(f))
    return total


@pytest.mark.slow  # a study and its trainers, killed and resumed
@pytest.mark.timeout(1800)
def test_a_study_killed_mid_training_resumes_and_reports(tmp_path):
    out = tmp_path / "study"
    runs = out / "runs"
    first, second = runs / "highway-rl-s0", runs / "highway-rl-llm-s0"
    # One run at a time, killed once the first run is finished and the second has a checkpoint.
    proc = _study(out, "--phase", "train", parallel=1)
    _wait_for(lambda: (second / "checkpoints" / f"dqn_{CHECKPOINT}_steps.zip").exists(), proc, 1200)
    trainers = subprocess.run(["pgrep", "-f", f"trainer.train --config {second}"],
                              capture_output=True, text=True).stdout.split()  # fmt: skip
    assert trainers, "the second run's trainer was not found"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # Nothing the study started outlives it (no second trainer on the same run later); a
    # trainer SIGTERMed by its study's death saves first (seconds on a busy box).
    deadline = time.monotonic() + 60
    while not all(_state(int(pid)) in ("gone", "Z") for pid in trainers):
        assert time.monotonic() < deadline, "the killed study's trainer lives on"
        time.sleep(0.2)
    assert json.loads((first / "progress.json").read_text())["done"] is True
    finished_at = (first / "model.zip").stat().st_mtime_ns

    proc = _study(out)
    output, _ = proc.communicate(timeout=1700)
    assert proc.returncode == 0, output[-3000:]
    assert "1 of 3 runs already done; training 2 (1 resumed from a checkpoint)" in output
    # The finished run was not trained again; the killed one continued from its checkpoint.
    assert (first / "model.zip").stat().st_mtime_ns == finished_at
    log = (second / "train.log").read_text()
    assert "resuming" in log and f"at {CHECKPOINT} steps" in log
    progress = json.loads((second / "progress.json").read_text())
    assert progress["done"] and progress["timesteps"] == TOTAL
    # Every step was asked once across the kill: the counts continued from the checkpoint.
    assert sum(progress["oracle_sources"].values()) + progress["oracle_missed"] == TOTAL
    # The episodes logged after the checkpoint were dropped, not counted twice (those cut by
    # the kill and by the end are not logged).
    assert TOTAL - 2 * DECISIONS <= _episode_steps(second) <= TOTAL

    # Evaluation: every run, plus the reference, on held-out seeds.
    with (out / "episodes.csv").open() as f:
        episodes = list(csv.DictReader(f))
    per = {(r["setting"], r["arm"]) for r in episodes}
    assert per == {("train", arm) for arm in ("rl", "rl+llm", "rl+surrogate", "llm")}
    assert len(episodes) == 3 * 2 + 2  # 3 runs x 2 episodes + the reference
    assert {int(r["episode_seed"]) for r in episodes} == {1_000_000, 1_000_001}
    reference = [r for r in episodes if r["arm"] == "llm"]
    assert all(float(r["agreement"]) == 1.0 for r in reference)

    # The report: per-seed values, intervals, differences, costs, figures.
    report = (out / "report.md").read_text()
    assert "### highway, `train` setting (2 episodes per run)" in report
    assert "| rl+llm | 1 |" in report and "| rl+llm − rl |" in report
    assert "P(rl+llm better than rl)" in report
    assert "two levels" in report  # the stated bootstrap method
    with (out / "runs.csv").open() as f:
        run_rows = {r["run"]: r for r in csv.DictReader(f)}
    assert int(run_rows["highway-rl-llm-s0"]["teacher_calls"]) > 0
    assert int(run_rows["highway-rl-s0"]["teacher_calls"]) == 0
    surrogate = run_rows["highway-rl-surrogate-s0"]
    assert int(surrogate["surrogate_answers"]) > 0
    assert int(surrogate["teacher_calls"]) < TOTAL  # the surrogate answered some steps
    with (out / "costs.csv").open() as f:
        costs = {r["arm"]: r for r in csv.DictReader(f)}
    assert int(costs["rl+surrogate"]["fit_calls"]) == 200
    assert float(costs["rl+llm"]["cost_per_run_usd"]) > 0
    for name in ("highway-learning.png", "highway-train.png"):
        assert (out / "figures" / name).stat().st_size > 5_000

    # A rerun has nothing left to do.
    proc = _study(out, "--phase", "train")
    output, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0 and "training" not in output.split("all 3")[0][-200:]
    assert (first / "model.zip").stat().st_mtime_ns == finished_at


@pytest.mark.slow  # the report's cost table asks an oracle process
def test_every_run_is_planned_in_dilus_setting_too(tmp_path):
    """The killed study above evaluates in the training setting only: here a study with DiLu's
    setting too evaluates every run and the reference there, on its own held-out seeds and in
    DiLu's preset (``trainer.evaluate --preset dilu``: tests/trainer/test_evaluate.py), and
    reports it beside the training setting."""
    study = load(SMOKE, [*SMALL, "env.highway.evaluate={train = 2, dilu = 1}"])
    layout = Layout(tmp_path / "study")
    evs = evaluations(study)
    dilu = [ev for ev in evs if ev.setting == "dilu"]
    assert sorted(ev.name for ev in dilu) == sorted([*(r.name for r in study.runs), "highway-llm"])
    assert {(ev.episodes, ev.seed0) for ev in dilu} == {(1, 1_100_000)}
    assert {(ev.episodes, ev.seed0) for ev in evs if ev.setting == "train"} == {(2, 1_000_000)}
    for run in study.runs:
        folder = layout.run_dir(run)
        folder.mkdir(parents=True)
        (folder / "config.json").write_text(
            json.dumps(run.config(folder, None).to_dict(), default=str)
        )
    for ev in evs:
        cmd = _eval_command(study, layout, ev, "http://127.0.0.1:1")
        options = {cmd[i]: cmd[i + 1] for i in range(len(cmd) - 1) if cmd[i].startswith("--")}
        assert (options["--episodes"], options["--seed0"]) == (str(ev.episodes), str(ev.seed0))
        assert options["--out"] == str(layout.evaluation_dir(ev))
        # DiLu's is its preset's setting; the training one is the runs' own (the reference's
        # given on its command line).
        assert options.get("--preset") == ("dilu" if ev.setting == "dilu" else None)
        assert ("--env-config" in cmd) == (ev.setting == "train" and ev.seed is None)
        write_evaluation(layout.evaluation_dir(ev), [
            episode("p", ev.seed0 + k, env_return=5.0 + k, crashed=k != 0)
            for k in range(ev.episodes)
        ])  # fmt: skip
    write_report(study, layout)
    with (layout.out / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {(r["setting"], r["arm"]) for r in rows} == {
        (setting, arm)
        for setting in ("train", "dilu")
        for arm in ("rl", "rl+llm", "rl+surrogate", "llm")
    }
    assert {int(r["episode_seed"]) for r in rows if r["setting"] == "dilu"} == {1_100_000}
    report = (layout.out / "report.md").read_text()
    assert "### highway, `train` setting (2 episodes per run)" in report
    assert "### highway, `dilu` setting (1 episodes per run)" in report
    assert (layout.out / "figures" / "highway-dilu.png").stat().st_size > 5_000


def test_a_changed_setting_is_refused_for_a_started_run(tmp_path):
    study = load(SMOKE, SMALL)
    run = study.runs[0]
    layout = Layout(tmp_path)
    folder = layout.run_dir(run)
    folder.mkdir(parents=True)
    config = run.config(folder, "http://127.0.0.1:1").to_dict()
    (folder / "config.json").write_text(json.dumps({**config, "learning_rate": 0.1}, default=str))
    with pytest.raises(StudyError, match="learning_rate"):
        check_same_config(run, folder)
    (folder / "config.json").write_text(json.dumps(config, default=str))
    check_same_config(run, folder)  # the oracle's URL may change between starts


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("arms=['rl', 'ppo']", "choose among"),
        ("env.highway.seeds=[0, 0]", "repeated seeds"),
        ("env.highway.evaluate={train = 2, dilu = 1, other = 3}", "unknown key"),
        ("train.timesteps=5", "unknown key"),  # set per env, not in [train]
        ("train.learnig_rate=0.1", "learnig_rate"),
        ("evaluation.seed0=5", "seed0"),
        ("surrogate.min_confidence=2", "min_confidence"),
        ("env.motorway.seeds=[0]", "env name"),
        ("novalue", "KEY=VALUE"),
        ("cost.latency=2", "unknown key"),
    ],
)
def test_bad_study_settings_are_named(override, message):
    with pytest.raises(StudyError, match=message):
        load(SMOKE, [override])


def test_roundabout_has_no_dilu_setting():
    with pytest.raises(StudyError, match="dilu setting is a highway setting"):
        load(SMOKE, ["env.roundabout.seeds=[0]", "env.roundabout.evaluate={dilu = 2}"])


def test_the_thesis_study_is_the_planned_grid():
    study = load(ROOT / "studies" / "thesis.toml")
    names = [r.name for r in study.runs]
    highway = [r for r in study.runs if r.env == "highway"]
    assert sorted({r.seed for r in highway if r.arm == "rl"}) == [0, 1, 2, 3, 4]
    assert sorted({r.seed for r in highway if r.arm == "rl+surrogate"}) == [0, 1, 2]
    assert {r.timesteps for r in highway} == {50_000}
    assert {r.timesteps for r in study.runs if r.env == "roundabout"} == {30_000}
    assert study.settings_of("highway") == {"train": 50, "dilu": 30}
    assert study.settings_of("roundabout") == {"train": 50}
    assert study.surrogate.labels == 3000 and study.surrogate.preprocessing == "scene"
    assert names[:3] == ["highway-rl-s0", "highway-rl-llm-s0", "highway-rl-surrogate-s0"]
    # The thesis's hyper-parameters: the trainer's defaults, weights 0.7 / 0.3.
    config = study.runs[1].config(Path("x"), None)
    assert (config.env_weight, config.llm_weight, config.learning_rate) == (0.7, 0.3, 5e-4)
    assert config.exploration_fraction == 0.7 and config.shaping == "oracle"
    assert os.cpu_count()  # --parallel defaults to it


def test_the_prompt_study_crosses_every_shaped_arm_with_every_variant():
    from trainer.study.report import comparisons
    from trainer.study.runner import evaluations

    study = load(ROOT / "studies" / "prompts.toml")
    assert study.teacher == "claude"
    labels = sorted({r.label for r in study.runs})
    assert labels == ["rl", "rl+llm/full", "rl+llm/minimal", "rl+llm/no_verification"]
    minimal = next(r for r in study.runs if r.label == "rl+llm/minimal")
    assert minimal.name == "highway-rl-llm-minimal-s0"
    assert minimal.config(Path("x"), None).prompt == "minimal"
    references = {(e.arm, e.prompt) for e in evaluations(study) if e.seed is None}
    assert ("llm/no_verification", "no_verification") in references and len(references) == 3
    assert ("rl+llm/minimal", "rl") in comparisons(labels)
    with pytest.raises(StudyError, match="not both"):
        load(ROOT / "studies" / "prompts.toml", ["train.prompt='full'"])
    with pytest.raises(StudyError, match="choose among"):
        load(ROOT / "studies" / "prompts.toml", ["prompts=['full', 'short']"])


def test_a_half_written_checkpoint_is_passed_over(tmp_path):
    from trainer.checkpoints import usable_checkpoint

    folder = tmp_path / "checkpoints"
    folder.mkdir()
    import zipfile

    with zipfile.ZipFile(folder / "dqn_100_steps.zip", "w") as archive:
        archive.writestr("data", "{}")
    (folder / "dqn_replay_buffer_100_steps.pkl").write_bytes(b"buffer")
    (folder / "dqn_200_steps.zip").write_bytes(b"PK\x03\x04 cut short by a kill")
    model, buffer = usable_checkpoint(tmp_path)
    assert model.name == "dqn_100_steps.zip" and buffer is not None
    assert (folder / "dqn_200_steps.zip.corrupt").exists()


def test_the_progress_line_counts_runs_finished_before_a_restart():
    from trainer.study.runner import _status

    study = load(SMOKE)
    first, *rest = study.runs
    render = _status(study, sum(r.timesteps for r in study.runs), [first])
    progress = {"timesteps": 10, "total": rest[0].timesteps, "steps_per_s": 5.0}
    rows = [(rest[0].name, progress, "running")]
    line = render(rows).splitlines()[0]
    assert f"1/{len(study.runs)} runs done, 1 running" in line
    assert f"{first.timesteps + 10:,}/" in line


def test_a_resume_with_the_surrogate_runs_done_needs_no_surrogate():
    """Session 7 found it: once every rl+surrogate run was done, a resume asked for the
    surrogate anyway (the oracles were chosen from all runs, not the runs left)."""
    from trainer.study import oracles

    study = load(ROOT / "studies" / "thesis.toml")
    left = {"rl", "rl+llm"}
    assert set(oracles.chains(study, None, arms=left)) == {"rl+llm"}
    assert oracles.chains(study, None, arms={"rl"}) == {}
    with pytest.raises(StudyError, match="surrogate prepared first"):
        oracles.chains(study, None)


def test_an_export_leaves_a_report_that_differs_only_in_when_it_was_written(tmp_path):
    from trainer.study.export import export

    study = load(SMOKE, SMALL)
    layout = Layout(tmp_path / "study")
    layout.out.mkdir(parents=True)
    report = layout.out / "report.md"
    dest = tmp_path / "results"
    report.write_text("# Study\n\n- written 2026-12-17 06:55 UTC on vm\n- 3 runs\n")
    export(study, layout, dest)
    exported = dest / f"{study.name}-report.md"
    assert "06:55" in exported.read_text()
    report.write_text("# Study\n\n- written 2026-12-17 11:31 UTC on vm\n- 3 runs\n")
    export(study, layout, dest)
    assert "06:55" in exported.read_text()  # only the date changed: left as it was
    report.write_text("# Study\n\n- written 2026-12-17 11:40 UTC on vm\n- 4 runs\n")
    export(study, layout, dest)
    assert "11:40" in exported.read_text() and "4 runs" in exported.read_text()


def test_an_export_keeps_each_studys_models_apart(tmp_path):
    """Two studies may name their runs alike (``highway-rl-llm-s0``): each study's models go
    under its own name, and one's export leaves the other's models as they were."""
    from dataclasses import replace

    from trainer.study.export import export

    study = load(SMOKE, SMALL)
    highway = [run for run in study.runs if run.env == "highway"]
    assert highway
    dest = tmp_path / "results"
    written = {}
    for name in ("first", "second"):
        named = replace(study, name=name)
        layout = Layout(tmp_path / name)
        for run in highway:
            source = layout.run_dir(run)
            source.mkdir(parents=True)
            (source / "model.zip").write_text(f"{name} {run.name}")
            (source / "config.json").write_text("{}")
            (source / "progress.json").write_text('{"done": true, "timesteps": 1, "total": 1}')
        layout.out.mkdir(parents=True, exist_ok=True)
        export(named, layout, dest)
        written[name] = dest / "models" / name / highway[0].name / "model.zip"
    assert written["first"].read_text() == f"first {highway[0].name}"
    assert written["second"].read_text() == f"second {highway[0].name}"
