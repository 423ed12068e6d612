"""A study's arms come from the registry (``trainer.arms``): a study file's own combination,
a tuned default, what the runner tells each run and each evaluation, the shield evaluated
beside every run, and the report of both. Without training (the smoke study trains)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from tests.helpers.study import episode, write_evaluation
from trainer.study import collect, oracles
from trainer.study.report import comparisons, write_report
from trainer.study.runner import Layout, _eval_command, check_same_config, evaluations
from trainer.study.spec import StudyError, load

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "studies" / "smoke.toml"
COMBO = "rl+llm+dqfd+shield"
TEACHING = [
    f"arms=['rl', 'rl+llm', 'rl+placebo', 'rl+jsrl', '{COMBO}']",
    f"arm.'{COMBO}'.train={{shaping = 'oracle', demonstrations = 2000, shield = true}}",
    f"arm.'{COMBO}'.chain='cache,{{teacher}}'",
    "arm.'rl+jsrl'.train.jump_start=5",
    "env.highway.seeds=[0]",
]


def test_a_study_file_defines_its_own_arm_and_tunes_a_registered_one():
    study = load(SMOKE, TEACHING)
    assert [r.name for r in study.runs] == [
        "highway-rl-s0",
        "highway-rl-llm-s0",
        "highway-rl-placebo-s0",
        "highway-rl-jsrl-s0",
        "highway-rl-llm-dqfd-shield-s0",
    ]
    configs = {r.arm: r.config(Path("x"), None) for r in study.runs}
    combo = configs[COMBO]
    assert (combo.shaping, combo.demonstrations, combo.shield) == ("oracle", 2000, True)
    assert (combo.method, combo.arm, combo.label) == (COMBO, COMBO, COMBO)
    assert combo.teacher == "heuristic via cache,heuristic"
    assert combo.learning_starts == 50  # the study's [train] reaches every arm
    assert configs["rl+jsrl"].jump_start == 5 and configs["rl+jsrl"].method == "rl+jsrl"
    assert configs["rl+placebo"].shaping == "placebo" and configs["rl+placebo"].teacher is None
    assert configs["rl"].teacher is None and configs["rl"].arm == "rl"
    # config.json names the method and the teacher.
    data = combo.to_dict()
    assert (data["method"], data["arm"], data["teacher"]) == (COMBO, COMBO, combo.teacher)
    # One oracle per arm that asks one, with its chain; the placebo and rl ask none.
    specs = oracles.chains(study, None)
    assert {name: spec.chain for name, spec in specs.items()} == {
        "rl+llm": "cache,heuristic",
        "rl+jsrl": "cache,heuristic",
        COMBO: "cache,heuristic",
    }
    pairs = comparisons([r.label for r in study.runs], study.catalog)
    assert (COMBO, "rl+llm") in pairs and (COMBO, "rl") in pairs
    assert ("rl+llm", "rl+placebo") in pairs and ("rl+placebo", "rl") in pairs
    assert ("rl+jsrl", "rl+llm") in pairs


def test_the_teacher_in_words_names_a_fake_profile_and_its_link():
    study = load(SMOKE, ["teacher='fake:assertive'", "arms=['rl+llm', 'rl+async']"])
    teachers = {r.arm: r.config(Path("x"), None).teacher for r in study.runs}
    assert teachers == {
        "rl+llm": "fake:assertive via cache,claude",
        "rl+async": "fake:assertive via cache,surrogate,claude,heuristic (async mode)",
    }


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("arms=['rl', 'ppo']", r"choose among \['rl', 'rl\+llm', .*'rl\+shield'\]"),
        ("arms=['rl', 'rl']", "each once"),
        ("train.shield=true", r"\[train\] \['shield'\]: these make a run's method"),
        ("train.arm='mine'", r"unknown key\(s\) \['arm'\]"),
        ("arm.'rl+jsrl'.train.shaping='oracle'", r"method rl\+llm\+jsrl, not rl\+jsrl"),
        ("arm.'rl+jsrl'.train.jump_start=-2", "jump_start must be >= 0, got -2"),
        ("arm.'rl+x'.chain='cache,{teacher}'", "train options that make its method"),
        ("arm.'rl+async'.chain='cache,{teacher}'", "the oracle of rl\\+async is its driver's"),
        ("env.highway.arm.'rl+nope'.seeds=[0]", r"unknown key\(s\) \['rl\+nope'\]"),
        ("evaluation.shield='yes'", "shield must be true or false"),
    ],
)
def test_bad_arms_are_named(override, message):
    with pytest.raises(StudyError, match=message):
        load(SMOKE, [override])


def test_an_arm_without_oracle_has_one_run_per_seed_whatever_the_prompts():
    study = load(SMOKE, ["arms=['rl+placebo', 'rl+llm']", "prompts=['full', 'minimal']"])
    labels = sorted({r.label for r in study.runs})
    assert labels == ["rl+llm/full", "rl+llm/minimal", "rl+placebo"]


def test_a_run_started_before_config_json_named_its_arm_is_no_change(tmp_path):
    """config.json of the committed thesis runs: no arm, method, teacher nor teaching fields."""
    study = load(ROOT / "studies" / "thesis.toml")
    for run in study.runs[:3]:
        folder = tmp_path / run.name
        folder.mkdir()
        committed = ROOT / "results" / "models" / "thesis" / run.name / "config.json"
        old = json.loads(committed.read_text())
        assert "arm" not in old and "teacher" not in old
        (folder / "config.json").write_text(json.dumps({**old, "out": str(folder)}))
        check_same_config(run, folder)
    # A teacher the trainer described itself (an arm that asks none) is no change either.
    placebo = load(SMOKE, ["arms=['rl+placebo']"]).runs[0]
    written = placebo.config(tmp_path / "p", None).to_dict()
    (tmp_path / "p").mkdir()
    written["teacher"] = "placebo: uniformly random actions, no oracle asked"
    (tmp_path / "p" / "config.json").write_text(json.dumps(written, default=str))
    check_same_config(placebo, tmp_path / "p")
    # Another teacher is.
    llm = load(SMOKE, ["arms=['rl+llm']"]).runs[0]
    (tmp_path / "l").mkdir()
    written = {**llm.config(tmp_path / "l", None).to_dict(), "teacher": "claude via cache,claude"}
    (tmp_path / "l" / "config.json").write_text(json.dumps(written, default=str))
    with pytest.raises(StudyError, match="teacher"):
        check_same_config(llm, tmp_path / "l")


def test_every_run_is_evaluated_by_its_arm_and_with_the_shield_too(tmp_path):
    study = load(
        SMOKE, [*TEACHING, "evaluation.shield=true", "env.highway.evaluate={train = 2, dilu = 0}"]
    )
    layout = Layout(tmp_path)
    evs = evaluations(study)
    assert len(evs) == 2 * (len(study.runs) + 1)  # every run and the reference, both ways
    shielded = [ev for ev in evs if ev.shield]
    assert {ev.folder for ev in shielded} == {"train-shield"}
    assert (
        layout.evaluation_dir(shielded[0]) == tmp_path / "eval" / "train-shield" / "highway-rl-s0"
    )
    run = next(r for r in study.runs if r.arm == COMBO)
    run_dir = layout.run_dir(run)
    run_dir.mkdir(parents=True)
    (run_dir / "config.json").write_text(
        json.dumps(run.config(run_dir, None).to_dict(), default=str)
    )
    ev = next(e for e in shielded if e.name == run.name)
    cmd = _eval_command(study, layout, ev, "http://127.0.0.1:1")
    assert cmd[cmd.index("--runs") + 1] == str(run_dir)
    assert cmd[cmd.index("--policies") + 1] == COMBO and "--shield" in cmd
    plain = next(e for e in evs if e.name == run.name and not e.shield)
    assert "--shield" not in _eval_command(study, layout, plain, "http://127.0.0.1:1")
    # The teacher driving itself, with the shield too.
    reference = next(e for e in shielded if e.seed is None)
    cmd = _eval_command(study, layout, reference, "http://127.0.0.1:1")
    assert cmd[cmd.index("--policies") + 1] == "llm" and "--shield" in cmd
    # A run started before config.json named its arm: by its shaping, as trainer.evaluate does.
    (run_dir / "config.json").write_text(json.dumps({"env": {}, "shaping": "oracle"}))
    cmd = _eval_command(study, layout, plain, "http://127.0.0.1:1")
    assert cmd[cmd.index("--policies") + 1] == "rl+llm"


def _evaluated(folder: Path, seed: int | None, interventions: int) -> None:
    write_evaluation(folder, [
        episode("p", 1_000_000 + k, env_return=5.0 + k + (seed or 0), crashed=k != 0,
                shield_interventions=interventions)
        for k in range(2)
    ])  # fmt: skip


@pytest.mark.slow  # the report's cost table asks an oracle process
def test_the_report_shows_every_setting_with_and_without_the_shield(tmp_path):
    study = load(
        SMOKE, [*TEACHING, "evaluation.shield=true", "env.highway.evaluate={train = 2, dilu = 0}"]
    )
    layout = Layout(tmp_path)
    for ev in evaluations(study):
        _evaluated(layout.evaluation_dir(ev), ev.seed, 3 if ev.shield else 0)
    rows = collect.episodes(study, layout)
    assert {(r["shield"], r["arm"]) for r in rows} >= {(True, COMBO), (False, COMBO), (True, "llm")}
    write_report(study, layout)
    report = (tmp_path / "report.md").read_text()
    assert "### highway, `train` setting (2 episodes per run)" in report
    assert "### highway, `train` setting, with the shield (2 episodes per run)" in report
    assert "| rl+llm+dqfd+shield − rl+llm |" in report
    assert "| rl+llm+dqfd+shield | 3.00 | 2 |" in report  # interventions per episode
    assert "evaluated twice" in report
    assert (tmp_path / "figures" / "highway-train-shield.png").is_file()
    with (tmp_path / "episodes.csv").open() as f:
        written = list(csv.DictReader(f))
    assert {r["shield"] for r in written} == {"True", "False"}
    assert {r["shield_interventions"] for r in written if r["shield"] == "True"} == {"3"}
    with (tmp_path / "runs.csv").open() as f:
        runs = {r["arm"]: r for r in csv.DictReader(f)}
    assert runs["rl+placebo"]["teacher_calls"] == "0"  # it asks no oracle


@pytest.mark.slow  # a whole study in its own process
@pytest.mark.timeout(1200)
def test_a_study_of_teaching_arms_trains_evaluates_with_and_without_the_shield(tmp_path):
    """A teaching arm end to end: a combination of the study file's own (demonstrations, the
    shield: its guide beside the overlap's subprocess envs, as a study trains by default),
    trained on its oracle, evaluated as trained and with the shield, reported both ways.

    One run, for the suite's time (each run is a trainer and two evaluations, processes that
    import SB3 and highway-env). The rest of the teaching arms' study path is the in-process
    tests' above: a registered arm tuned in the file and what its run is told, the placebo that
    asks no oracle and has no teacher calls, the ``llm`` reference's evaluation with the shield,
    the report of several arms both ways; tests/study/test_study.py runs the whole path with the
    reference and a resume; every teaching method trains in tests/trainer/test_teaching_runs.py."""
    import subprocess
    import sys

    out = tmp_path / "study"
    overrides = [
        f"arms=['{COMBO}']",
        f"arm.'{COMBO}'.train={{shaping='oracle', demonstrations=30, demo_pretrain=10, "
        "shield=true}",
        "reference=false",
        "env.highway.seeds=[0]",
        "env.highway.timesteps=100",
        "train.checkpoint_every=100",
        # Five other vehicles (not 20) and 20 s episodes, as in tests/study/test_study.py: cheaper
        # steps for the run, its overlap's env and its evaluations.
        "env.highway.config={vehicles_count = 5, duration = 20}",
        "env.highway.evaluate={train = 1, dilu = 0}",
        "evaluation.shield=true",
        "cost.samples=5",  # the prompt sizes the cost table prices on: any number will do here
    ]
    cmd = [sys.executable, "-m", "trainer.study", str(SMOKE), "--out", str(out), "--parallel",
           "2", "--refresh", "5", *(a for o in overrides for a in ("--set", o))]  # fmt: skip
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1100)
    assert done.returncode == 0, (done.stdout + done.stderr)[-3000:]
    config = json.loads(
        (out / "runs" / "highway-rl-llm-dqfd-shield-s0" / "config.json").read_text()
    )
    assert (config["arm"], config["method"]) == (COMBO, COMBO)
    assert config["teacher"] == "heuristic via cache,heuristic" and config["demonstrations"] == 30
    assert config["overlap"] is None  # the default: overlapped, being shaped
    with (out / "episodes.csv").open() as f:
        episodes = list(csv.DictReader(f))
    assert {(r["shield"], r["arm"]) for r in episodes} == {("True", COMBO), ("False", COMBO)}
    assert all(r["shield_interventions"] == "0" for r in episodes if r["shield"] == "False")
    assert all(int(r["shield_interventions"]) >= 0 for r in episodes)
    report = (out / "report.md").read_text()
    assert "### highway, `train` setting (1 episodes per run)" in report
    assert "### highway, `train` setting, with the shield (1 episodes per run)" in report
    assert f"| {COMBO} − rl+llm |" not in report  # rl+llm is not an arm of this study
    with (out / "runs.csv").open() as f:
        runs = {r["arm"]: r for r in csv.DictReader(f)}
    assert runs[COMBO]["demo_calls"] == "30" and int(runs[COMBO]["teacher_calls"]) > 30


def test_a_runs_demonstrations_count_as_teacher_calls(tmp_path):
    """Each demonstration step was one teacher call (trainer.teaching.demonstrations): the
    study's runs.csv adds them to the calls the trainer's answers came from."""
    import json

    import numpy as np

    from trainer.study import collect
    from trainer.study.layout import Layout
    from trainer.study.spec import resolve

    study = resolve(
        {
            "arms": ["rl+dqfd", "rl+llm"],
            "env": {"highway": {"seeds": [0], "timesteps": 100}},
        }
    )
    layout = Layout(tmp_path)
    for run in study.runs:
        folder = layout.run_dir(run)
        folder.mkdir(parents=True)
        (folder / "model.zip").write_bytes(b"")
        progress = {"done": True, "timesteps": 100, "total": 100, "oracle_asked": 100,
                    "oracle_sources": {"heuristic": 90, "cache": 10}}  # fmt: skip
        (folder / "progress.json").write_text(json.dumps(progress))
    dqfd = next(r for r in study.runs if r.arm == "rl+dqfd")
    np.savez(layout.run_dir(dqfd) / "demonstrations.npz", actions=np.zeros(37, dtype=np.int64))
    rows = {r["arm"]: r for r in collect.runs(study, layout, None)}
    assert rows["rl+dqfd"]["teacher_calls"] == 90 + 37 and rows["rl+dqfd"]["demo_calls"] == 37
    assert rows["rl+llm"]["teacher_calls"] == 90 and "demo_calls" not in rows["rl+llm"]
