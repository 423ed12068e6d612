"""The study's rl+async arm and fake teacher, without training: the keys of a study file and their
errors, the budget pace, the driver's files, the ledger in runs.csv and the non-inferiority line.
The end-to-end run is tests/study/test_async_study.py (a study killed mid-way and resumed)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from trainer.study.asynchronous import TEACHER_CALLS, AsyncRun, AsyncSpec
from trainer.study.runner import Layout, run_done
from trainer.study.spec import StudyError, load

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "studies" / "smoke.toml"
ASYNC = ["teacher='fake:assertive'", "arms=['rl+llm', 'rl+async']"]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["async.bootstrap=0"], r"\[async\] bootstrap must be a positive integer, got 0"),
        (["async.bootstrap=1000", "async.calls=1000"], r"bootstrap must be below calls \(1000\)"),
        (["async.calls=-5"], r"\[async\] calls must be a positive integer, got -5"),
        (["async.tranche_every=1.5"], r"tranche_every must be a positive integer, got 1.5"),
        (["async.distill_every=1"], r"distill_every must be at least 2"),
        (["async.min_confidence=1.2"], r"min_confidence must be a number in \[0, 1\], got 1.2"),
        (["async.latency_s=-1"], r"latency_s must be a number of seconds in \[0, 600\), got -1"),
        (["async.model='gbm'"], r"\[async\] model must be one of .*'xgb'.*, got 'gbm'"),
        (["async.latenc_s=1"], r"\[async\]: unknown key\(s\) \['latenc_s'\]"),
        (["teacher_latency_s='slow'"], r"teacher_latency_s must be seconds .*'slow'"),
        (["report.noninferiority={'rl+async' = ['rl', 0.05]}"], r"arm 'rl' is not an arm"),
        (["report.noninferiority={'rl+async' = ['rl+llm', 5]}"], r"margin must be in \(0, 1\)"),
        (["report.noninferiority={'rl+async' = 'rl+llm'}"], r"must be \[reference arm, margin\]"),
        (["report.noninferior=1"], r"\[report\]: unknown key\(s\) \['noninferior'\]"),
    ],
)
def test_bad_async_settings_are_named(overrides, message):
    with pytest.raises(StudyError, match=message):
        load(SMOKE, [*ASYNC, *overrides])


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["arms=['rl+async']"], r"rl\+async needs an LLM teacher .* not teacher 'heuristic'"),
        (["teacher='fake:reckless'"], r"teacher 'fake:reckless': choose among .*fake:assertive"),
        (["teacher_latency_s=1.0"], r"teacher_latency_s is a fake teacher's latency.*heuristic"),
        (["teacher='claude'", "async.latency_s=1.0"], r"\[async\] latency_s is a fake teacher's"),
        ([*ASYNC, "env.roundabout.seeds=[0]"], r"\[env.roundabout\]: rl\+async is a highway arm"),
    ],
)
def test_the_arm_and_the_teacher_must_fit(overrides, message):
    with pytest.raises(StudyError, match=message):
        load(SMOKE, overrides)


def test_a_fake_teacher_is_the_claude_link():
    study = load(SMOKE, [*ASYNC, "teacher_latency_s=0.2"])
    assert (study.teacher_link, study.fake_profile, study.teacher_latency_s) == (
        "claude", "assertive", 0.2,
    )  # fmt: skip
    assert load(SMOKE).teacher_link == "heuristic" and load(SMOKE).fake_profile is None
    # A real LLM teacher may shape rl+async too (its latency is its own).
    assert load(SMOKE, ["teacher='claude'", "arms=['rl+async']"]).uses_async


def test_the_fake_profiles_and_distill_models_are_those_of_their_packages():
    from surrogate.pipeline import MODELS
    from trainer.study.asynchronous import DISTILL_MODELS
    from trainer.study.teachers import FAKE_PROFILES

    teacher = pytest.importorskip("fakes.teacher")
    assert set(FAKE_PROFILES) == set(teacher.PROFILES)
    assert DISTILL_MODELS == MODELS


def test_the_async_teacher_study_is_the_planned_grid():
    from trainer.study.report import comparisons

    study = load(ROOT / "studies" / "async_teacher.toml")
    assert study.teacher == "fake:assertive" and study.teacher_latency_s == 0.0
    assert sorted({r.arm for r in study.runs}) == ["rl+async", "rl+llm"]
    assert {r.env for r in study.runs} == {"highway"}
    assert sorted({r.seed for r in study.runs}) == [0, 1, 2] and len(study.runs) == 6
    assert {r.timesteps for r in study.runs} == {50_000}
    assert study.settings_of("highway") == {"train": 50, "dilu": 30} and study.reference
    assert study.async_spec == AsyncSpec(latency_s=1.5, bootstrap=300, calls=1000)
    assert study.noninferiority == {"rl+async": ("rl+llm", 0.05)}
    assert ("rl+async", "rl+llm") in comparisons(["rl+llm", "rl+async", "llm"])
    config = next(r for r in study.runs if r.arm == "rl+async").config(Path("x"), None)
    assert config.shaping == "oracle" and (config.env_weight, config.llm_weight) == (0.7, 0.3)


def test_the_budget_grows_by_equal_shares_to_the_total():
    spec = AsyncSpec(bootstrap=300, calls=1000, tranche_every=1000)
    limits = [spec.tranche_limit(step, 290, 50_000) for step in range(0, 50_001, 500)]
    assert limits[0] == 290 + round(710 / 50)  # the first tranche before the first step
    assert all(a <= b for a, b in itertools.pairwise(limits))
    assert limits[-1] == 1000 and spec.tranche_limit(49_999, 290, 50_000) == 1000
    # A run shorter than one tranche gets the whole budget at once.
    assert AsyncSpec(tranche_every=1000).tranche_limit(0, 300, 400) == 1000


class _Admin:
    """What the pacer sees of the oracle: GET and PUT /budget."""

    def __init__(self, limit: int) -> None:
        self.limits = [limit]

    def budget(self):
        return {"limit_calls": self.limits[-1]}

    def set_budget(self, limit_calls: int):
        self.limits.append(limit_calls)


def test_the_pacer_follows_the_run_and_never_lowers_the_budget(tmp_path):
    from trainer.study.async_run import Pacer

    spec = AsyncSpec(bootstrap=10, calls=50, tranche_every=100)
    admin = _Admin(limit=10)
    pacer = Pacer(admin, tmp_path, spec, start=10, timesteps=400)  # type: ignore[arg-type]
    for steps in (0, 150, 399, 120):  # the last: a resume from an earlier checkpoint
        (tmp_path / "progress.json").write_text(json.dumps({"timesteps": steps}))
        pacer.step()
    assert admin.limits == [10, 20, 30, 50]


def test_the_driver_refuses_a_bad_async_json(tmp_path):
    job = AsyncRun(AsyncSpec(), tmp_path, "claude", "fake:assertive", 0, {"A": "b"})
    assert AsyncRun.from_json(job.to_json()) == job
    data = json.loads(job.to_json())
    with pytest.raises(StudyError, match=r"unknown key\(s\) \['extra'\]"):
        AsyncRun.from_json(json.dumps({**data, "extra": 1}))
    with pytest.raises(StudyError, match="link must be claude or openai, got 'heuristic'"):
        AsyncRun.from_json(json.dumps({**data, "link": "heuristic"}))
    with pytest.raises(StudyError, match=r"bootstrap must be below calls"):
        AsyncRun.from_json(json.dumps({**data, "spec": {"bootstrap": 5, "calls": 5}}))


def _finished(run_dir: Path, sources: dict[str, int]) -> None:
    run_dir.mkdir(parents=True)
    (run_dir / "model.zip").write_bytes(b"")
    progress = {
        "done": True,
        "timesteps": 400,
        "total": 400,
        "oracle_asked": 400,
        "oracle_sources": sources,
        "oracle_deferred": sources.get("heuristic", 0),
    }
    (run_dir / "progress.json").write_text(json.dumps(progress))


def test_an_async_runs_teacher_calls_are_its_oracles_ledger(tmp_path):
    from trainer.study import collect

    study = load(SMOKE, [*ASYNC, "env.highway.seeds=[0]", "env.highway.timesteps=400"])
    layout = Layout(tmp_path)
    llm, run = study.runs
    _finished(layout.run_dir(llm), {"claude": 350, "cache": 50})
    _finished(layout.run_dir(run), {"cache": 120, "surrogate": 200, "heuristic": 80})
    assert not run_done(run, layout.run_dir(run))  # trained, but its ledger is not written yet
    ledger = {"calls": 57, "bootstrap_calls": 30, "spent_usd": 0.01,
              "distiller": {"rounds": 3, "decisions": {"swapped": 2, "kept": 1}}}  # fmt: skip
    (layout.run_dir(run) / TEACHER_CALLS).write_text(json.dumps(ledger))
    assert run_done(run, layout.run_dir(run))
    rows = {r["arm"]: r for r in collect.runs(study, layout, None)}
    assert rows["rl+llm"]["teacher_calls"] == 350  # the claude link's answers
    async_row = rows["rl+async"]
    assert async_row["teacher_calls"] == 57  # the ledger, not a source count (no claude source)
    assert (async_row["bootstrap_calls"], async_row["deferred_answers"]) == (30, 80)
    assert (async_row["distiller_rounds"], async_row["distiller_swaps"]) == (3, 2)


def _episodes(arm: str, seeds: list[int], success: float, n: int = 200) -> list[dict]:
    rng = np.random.default_rng(len(arm))
    return [
        {"arm": arm, "seed": seed, "success": float(rng.random() < success)}
        for seed in seeds
        for _ in range(n)
    ]


def test_the_noninferiority_line_reads_the_lower_end_of_the_interval():
    from trainer.study.report import noninferiority_lines

    arms = ["rl+llm", "rl+async"]
    margins = {"rl+async": ("rl+llm", 0.05)}
    close = _episodes("rl+llm", [0, 1, 2], 0.80) + _episodes("rl+async", [0, 1, 2], 0.80)
    (line,) = noninferiority_lines(close, arms, margins)
    assert line.startswith("- Non-inferiority of success rate [0-1], margin 5 points: ")
    assert "rl+async − rl+llm = " in line and "is above -5%: **non-inferior**" in line
    worse = _episodes("rl+llm", [0, 1, 2], 0.85) + _episodes("rl+async", [0, 1, 2], 0.60)
    (line,) = noninferiority_lines(worse, arms, margins)
    assert "is not above -5%: non-inferiority **not shown**" in line
    # Nothing to say without the reference's episodes.
    assert noninferiority_lines(_episodes("rl+async", [0], 0.8), arms, margins) == []


def test_a_changed_async_setting_is_refused_for_a_started_run(tmp_path):
    from trainer.study.asynchronous import ASYNC_JSON
    from trainer.study.runner import async_job, check_same_async

    study = load(SMOKE, [*ASYNC, "env.highway.seeds=[0]"])
    layout, run = Layout(tmp_path), study.runs[1]
    folder = layout.run_dir(run)
    folder.mkdir(parents=True)
    started = async_job(study, layout, run, {"ANTHROPIC_BASE_URL": "http://127.0.0.1:1"})
    (folder / ASYNC_JSON).write_text(started.to_json())
    check_same_async(async_job(study, layout, run, {}), folder)  # another URL is no change
    again = load(SMOKE, [*ASYNC, "env.highway.seeds=[0]", "async.calls=2000"])
    with pytest.raises(StudyError, match=r"other settings \(spec: .*calls=1000"):
        check_same_async(async_job(again, layout, again.runs[1], {}), folder)
