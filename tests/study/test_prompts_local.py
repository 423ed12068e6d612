"""``studies/prompts_local.toml`` (issue 30: Q3 with the local model as the teacher) parses and
plans without training, in the thesis study's settings, and ``[evaluation] agreement``: the
runs' agreement column asked of the heuristic, so that their evaluations do not wait on a slow
teacher (the llm reference, the teacher driving, still asks it)."""

from __future__ import annotations

from pathlib import Path

import pytest

from trainer.study.evaluations import agreement_oracle, evaluations
from trainer.study.report import _header
from trainer.study.runner import Layout, async_job
from trainer.study.spec import StudyError, load

ROOT = Path(__file__).resolve().parents[2]
STUDY = ROOT / "studies" / "prompts_local.toml"


def test_the_local_prompt_study_plans_nine_async_runs_in_the_thesis_settings(tmp_path) -> None:
    study = load(STUDY)
    thesis = load(ROOT / "studies" / "thesis.toml")
    assert study.teacher == "openai" and study.teacher_link == "openai" and study.reference
    names = sorted(r.name for r in study.runs)
    assert len(names) == 9 and names[0] == "highway-rl-async-full-s0"
    assert sorted({r.label for r in study.runs}) == [
        "rl+async/full", "rl+async/minimal", "rl+async/no_verification"]  # fmt: skip
    assert sorted({r.seed for r in study.runs}) == [0, 1, 2]
    shaped = next(r for r in thesis.runs if r.label == "rl+llm")
    for run in study.runs:
        mine, theirs = run.config(Path("x"), None), shaped.config(Path("x"), None)
        assert mine.prompt == run.prompt and mine.shaping == "oracle"
        for field in (
            "env",
            "timesteps",
            "learning_rate",
            "gamma",
            "env_weight",
            "llm_weight",
            "exploration_fraction",
            "buffer_size",
            "net_arch",
            "checkpoint_every",
        ):
            assert getattr(mine, field) == getattr(theirs, field), field  # fmt: skip
        assert run.evaluate == shaped.evaluate
        job = async_job(study, Layout(tmp_path), run, {})
        assert job.link == "openai" and job.spec.calls == 1000 and job.spec.bootstrap == 300
    assert (study.seed0, study.eval_seed0("dilu")) == (thesis.seed0, thesis.eval_seed0("dilu"))
    (rl,) = study.references
    assert rl.label == "rl (thesis)" and {r.policy for r in rl.runs} == {"rl"}
    assert [r.path for r in rl.runs] == [
        ROOT / "results/models/thesis" / f"highway-rl-s{seed}" for seed in range(5)]  # fmt: skip
    evs = evaluations(study)
    assert len(evs) == 2 * (9 + 5 + 3)  # runs, committed rl runs and the llm reference x 2 settings
    asks = {(ev.arm, agreement_oracle(study, ev)) for ev in evs}
    assert ("llm/minimal", "eval") in asks and ("rl (thesis)", "eval-heuristic") in asks
    assert {o for a, o in asks if a.startswith("rl+async")} == {"eval-heuristic"}


def test_evaluation_agreement_defaults_to_the_teacher_and_is_checked() -> None:
    default = load(ROOT / "studies" / "prompts.toml")
    assert default.agreement == "teacher"
    assert {agreement_oracle(default, ev) for ev in evaluations(default)} == {"eval"}
    with pytest.raises(StudyError, match="agreement: one of \\['teacher', 'heuristic'\\]"):
        load(STUDY, ["evaluation.agreement='model'"])


def test_the_report_says_whose_agreement_the_runs_have(tmp_path) -> None:
    header = "\n".join(_header(load(STUDY), Layout(tmp_path), []))
    assert (
        "agreement: the trained runs' and the committed references' is with the heuristic" in header
    )
    plain = "\n".join(
        _header(load(STUDY, ["evaluation.agreement='teacher'"]), Layout(tmp_path), [])
    )
    assert "is with the heuristic" not in plain
