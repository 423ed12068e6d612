"""A study's ``[choice]`` and ``[references]`` without training: the file's tables checked,
the choice's scoring, the evaluations each phase asks for, ``choice.json`` written once, and
the report's Choice and Targets sections (``test_study_choice_run.py`` runs a study of them)."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from tests.helpers.study import episode, write_evaluation
from trainer.study import choice as choosing
from trainer.study import collect, confirmation
from trainer.study import report as report_module
from trainer.study.choice import Choice, best, per_seed_scores
from trainer.study.collect import pricing
from trainer.study.evaluations import _eval_command, evaluations
from trainer.study.layout import Layout
from trainer.study.report import write_report
from trainer.study.spec import StudyError, load

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "studies" / "smoke.toml"
THESIS = ROOT / "results" / "models" / "thesis"
ARMS = "arms=['rl+llm', 'rl+placebo', 'rl+jsrl']"
CHOICE = [
    ARMS,
    "env.highway.seeds=[0, 1]",
    "env.highway.evaluate={train = 3, dilu = 2}",
    "choice.episodes=2",
    "choice.seed0=1300000",
    "choice.confirm_seeds=[2]",
]


def _references(*runs: str, label: str = "rl (thesis)") -> str:
    paths = ", ".join(f"'{run}'" for run in runs)
    return f"references.'{label}'.runs=[{paths}]"


def test_a_choice_is_declared_with_its_defaults():
    study = load(SMOKE, CHOICE)
    spec = study.choice
    assert spec is not None
    assert (spec.score, spec.setting, spec.tag) == ("success_at_speed", "dilu", "val-dilu")
    assert spec.among == ("rl+llm", "rl+placebo", "rl+jsrl")  # every arm of the study
    assert (spec.episodes, spec.seed0, spec.confirm_seeds) == (2, 1_300_000, (2,))
    assert spec.higher_is_better
    crashed = load(SMOKE, [*CHOICE, "choice.score='crashed'", "choice.among=['rl+jsrl', 'rl+llm']"])
    assert crashed.choice is not None and not crashed.choice.higher_is_better
    assert crashed.choice.among == ("rl+llm", "rl+jsrl")  # in the study's arms order


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("choice.seed0=1000002", r"overlap the test setting 'train'.s episodes 1000000..1000002"),
        ("choice.seed0=1099999", r"overlap the test setting 'dilu'"),
        ("choice.seed0=5000", "seed0 must be an integer >= 10000"),
        ("choice.episodes=0", "episodes must be an integer >= 1"),
        ("choice.among=['rl']", r"among \['rl'\]: not arms of the study"),
        ("choice.confirm_seeds=[1, 2]", r"confirm_seeds \[1\] are screening seeds of candidate"),
        ("choice.score='speed'", "choose 'success_at_speed' or a metric"),
        ("choice.setting='motorway'", "setting 'motorway'"),
        ("choice.seeds=[3]", r"unknown key\(s\) \['seeds'\]"),
        ("reference=false", "needs the llm reference"),
        ("env.roundabout.seeds=[0]", "a study of one env"),
    ],
)
def test_a_bad_choice_is_named(override, message):
    with pytest.raises(StudyError, match=message):
        load(SMOKE, [*CHOICE, override])


def test_a_choice_needs_its_episodes_seeds_and_confirmation_declared():
    with pytest.raises(StudyError, match=r"needs \['confirm_seeds', 'seed0'\]"):
        load(SMOKE, [ARMS, "choice.episodes=2"])


def test_the_screening_runs_are_the_grid_of_the_file_without_the_new_tables():
    """The teaching study trains from today's grid: a [choice] and [references] added to its
    file change neither the names nor the configs of its runs."""
    plain = load(SMOKE, CHOICE[:3])
    more = load(SMOKE, [*CHOICE, _references(str(THESIS / "highway-rl-s0"))])
    assert [r.name for r in more.runs] == [r.name for r in plain.runs]
    for before, after in zip(plain.runs, more.runs, strict=True):
        folder = Path("runs") / before.name
        assert after.config(folder, None).to_dict() == before.config(folder, None).to_dict()


def test_references_are_committed_model_directories(tmp_path):
    run = tmp_path / "highway-rl-llm-s3"
    shutil.copytree(THESIS / "highway-rl-llm-s3", run)
    relative = "results/models/thesis/highway-rl-llm-s1"  # from the repository root
    study = load(SMOKE, [*CHOICE, _references(str(run), relative)])
    (reference,) = study.references
    assert [(r.seed, r.policy, r.env) for r in reference.runs] == [
        (3, "rl+llm", "highway"),  # by its config.json: seed, shaping oracle
        (1, "rl+llm", "highway"),
    ]
    assert reference.runs[1].path == ROOT / relative
    assert reference.slug == "rl-thesis" and reference.name(reference.runs[0]) == "ref-rl-thesis-s3"
    (run / "model.zip").unlink()
    with pytest.raises(StudyError, match=r"highway-rl-llm-s3 has no model\.zip"):
        load(SMOKE, [*CHOICE, _references(str(run))])
    (run / "model.zip").write_text("a model")
    (run / "config.json").unlink()
    with pytest.raises(StudyError, match=r"has no config\.json"):
        load(SMOKE, [*CHOICE, _references(str(run))])
    seeds = _references(str(THESIS / "highway-rl-s0"), str(THESIS / "highway-rl-llm-s0"))
    with pytest.raises(StudyError, match=r"training seeds \[0, 0\] repeat"):
        load(SMOKE, [*CHOICE, seeds])
    mixed = _references(str(THESIS / "highway-rl-s0"), str(THESIS / "highway-rl-llm-s1"))
    with pytest.raises(StudyError, match=r"several policies \['rl', 'rl\+llm'\]"):
        load(SMOKE, [*CHOICE, mixed])
    with pytest.raises(StudyError, match="a reference's label is its own"):
        load(SMOKE, [*CHOICE, _references(str(THESIS / "highway-rl-s0"), label="rl+llm")])


def _rows(arm: str, seed: int | None, speeds: list[float], crashed: list[bool]) -> list[dict]:
    return [
        {"env": "highway", "setting": "val-dilu", "arm": arm, "seed": "" if seed is None else seed,
         "episode_seed": 1_300_000 + k, "mean_speed": v, "crashed": c, "success": not c}
        for k, (v, c) in enumerate(zip(speeds, crashed, strict=True))
    ]  # fmt: skip


def test_the_choice_scores_each_run_and_takes_the_best_mean_first_in_order_on_a_tie():
    rows = _rows("llm", None, [20.0, 20.0], [False, False])  # the bar: 0.9 x 20 = 18 m/s
    rows += _rows("rl+llm", 0, [19.0, 17.0], [False, False])  # 0.5
    rows += _rows("rl+llm", 1, [19.0, 19.0], [False, True])  # 0.5
    rows += _rows("rl+jsrl", 0, [25.0, 25.0], [True, False])  # 0.5
    rows += _rows("rl+jsrl", 1, [25.0, 25.0], [False, True])  # 0.5
    rows += _rows("rl+placebo", 0, [18.0, 30.0], [False, False])  # 1.0
    scores = per_seed_scores(rows, "success_at_speed")
    assert scores == {
        "rl+llm": {0: 0.5, 1: 0.5},
        "rl+jsrl": {0: 0.5, 1: 0.5},
        "rl+placebo": {0: 1.0},
    }
    assert best(scores, ["rl+llm", "rl+jsrl", "rl+placebo"]) == "rl+placebo"
    assert best(scores, ["rl+jsrl", "rl+llm"]) == "rl+jsrl"  # a tie: the first
    assert best(scores, ["rl+llm", "rl+jsrl"]) == "rl+llm"
    crashes = per_seed_scores(rows, "crashed")
    assert crashes["rl+placebo"] == {0: 0.0} and crashes["rl+llm"] == {0: 0.0, 1: 0.5}
    assert best(crashes, ["rl+llm", "rl+placebo"], higher_is_better=False) == "rl+placebo"
    with pytest.raises(StudyError, match=r"no validation score of \['rl\+dqfd'\]"):
        best(scores, ["rl+llm", "rl+dqfd"])
    with pytest.raises(StudyError, match="cannot be scored"):
        per_seed_scores([r for r in rows if r["arm"] != "llm"], "success_at_speed")


def _write_episodes(folder: Path, seed0: int, n: int, seed: int | None, arm: str) -> None:
    """A finished evaluation: ``n`` episodes, the llm reference faster and never crashing."""
    rows = []
    for k in range(n):
        crashed = arm != "llm" and (k + (seed or 0)) % 3 == 0
        speed = 24.0 if arm == "llm" else 20.0 + (seed or 0) + (2.0 if arm == "rl+jsrl" else 0)
        rows.append(episode(arm, seed0 + k, env_return=5.0 + k, crashed=crashed,
                            mean_speed=speed, shield_interventions=1))  # fmt: skip
    write_evaluation(folder, rows)


def _finish(study, layout: Layout, kind: str) -> None:
    for ev in evaluations(study, kind):  # type: ignore[arg-type]
        folder = layout.evaluation_dir(ev)
        if not folder.exists():
            _write_episodes(folder, ev.seed0, ev.episodes, ev.seed, ev.arm)


def _trained(layout: Layout, study) -> None:
    for run in study.runs:
        folder = layout.run_dir(run)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "config.json").write_text(
            json.dumps(run.config(folder, None).to_dict(), default=str)
        )
        (folder / "model.zip").write_text("a model")
        progress = {"done": True, "timesteps": run.timesteps, "total": run.timesteps}
        (folder / "progress.json").write_text(json.dumps(progress))


def test_the_phases_ask_for_validations_then_the_chosen_arms_tests(tmp_path, capsys):
    references = _references(str(THESIS / "highway-rl-s0"), str(THESIS / "highway-rl-s1"))
    study = load(SMOKE, [*CHOICE, "evaluation.shield=true", references])
    layout = Layout(tmp_path)
    validations = evaluations(study, "validation")
    assert {(ev.arm, ev.seed) for ev in validations} == {
        *((arm, seed) for arm in ("rl+llm", "rl+placebo", "rl+jsrl") for seed in (0, 1)),
        ("llm", None),
    }
    assert {(ev.folder, ev.seed0, ev.episodes, ev.shield) for ev in validations} == {
        ("val-dilu", 1_300_000, 2, False)
    }
    # Before the choice: the tests of the references and the teacher only.
    tests = evaluations(study, "test")
    assert {ev.arm for ev in tests} == {"rl (thesis)", "llm"}
    assert len(tests) == 2 * 2 * 3  # 2 settings x shield or not x (2 reference runs + llm)
    ref = next(ev for ev in tests if ev.arm == "rl (thesis)" and ev.setting == "train")
    cmd = _eval_command(study, layout, ref, "http://127.0.0.1:1")
    assert cmd[cmd.index("--runs") + 1] == str(THESIS / "highway-rl-s0")
    assert cmd[cmd.index("--policies") + 1] == "rl"
    assert json.loads(cmd[cmd.index("--env-config") + 1]) == json.loads(
        study.setting_config("highway", "train").to_json()
    )
    assert layout.evaluation_dir(ref) == tmp_path / "eval" / "train" / "ref-rl-thesis-s0"
    _trained(layout, study)
    val = next(ev for ev in validations if ev.arm == "rl+jsrl")
    cmd = _eval_command(study, layout, val, "http://127.0.0.1:1")
    assert cmd[cmd.index("--seed0") + 1] == "1300000" and "--preset" in cmd
    assert "--shield" not in cmd and cmd[cmd.index("--out") + 1].endswith("val-dilu/" + val.name)

    assert confirmation.choose(study, layout) is None  # nothing validated yet
    assert "waiting for 7 of 7 validation evaluations" in capsys.readouterr().out
    _finish(study, layout, "validation")
    made = confirmation.choose(study, layout)
    assert made is not None and made.chosen == "rl+jsrl"  # faster, as safe as the others
    written = layout.choice.read_text()
    assert json.loads(written)["means"]["rl+jsrl"] == made.means["rl+jsrl"]
    # Written once: a second choose reads it back.
    assert confirmation.choose(study, layout) == made and layout.choice.read_text() == written

    confirmed = confirmation.confirmed(study, layout)
    assert confirmed.chosen == "rl+jsrl"
    extra = [r for r in confirmed.runs if r not in study.runs]
    assert [r.name for r in extra] == ["highway-rl-jsrl-s2"]
    first = next(r for r in study.runs if r.name == "highway-rl-jsrl-s0")
    assert extra[0].config(Path("x"), None).to_dict() == {
        **first.config(Path("x"), None).to_dict(),
        "seed": 2,
    }
    assert [r.name for r in confirmed.screening] == [r.name for r in study.runs]
    tests = evaluations(confirmed, "test")
    assert {(ev.arm, ev.seed) for ev in tests} == {
        ("rl+jsrl", 0), ("rl+jsrl", 1), ("rl+jsrl", 2), ("rl (thesis)", 0), ("rl (thesis)", 1),
        ("llm", None),
    }  # fmt: skip
    # The confirmation runs are not validated: the screening runs alone chose.
    assert evaluations(confirmed, "validation") == validations

    # A changed [choice] is refused, naming what changed.
    changed = load(SMOKE, [*CHOICE, "evaluation.shield=true", references, "choice.episodes=3"])
    with pytest.raises(StudyError, match=r"chose rl\+jsrl under another \[choice\].*episodes"):
        confirmation.confirmed(changed, layout)
    with pytest.raises(StudyError, match="a choice is made once"):
        confirmation.choose(changed, layout)


def _panels_listed(monkeypatch) -> dict[str, set[str]]:
    """The report's metric panels recorded, not drawn (``tests/study/test_figures.py`` draws
    them; six of them drawn here were most of this test's time): figure name -> its arms."""
    listed: dict[str, set[str]] = {}

    def listing(stats, path: Path, *, title: str) -> Path:
        assert stats and title
        listed[path.name] = {s.arm for s in stats}
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")
        return path

    monkeypatch.setattr(report_module, "metric_panels", listing)
    return listed


def _priced_once(monkeypatch) -> None:
    """The study's counterfactual pricing (its own oracle process, the prompts measured on
    ``[cost] samples`` observations) measured by the first report, reused by the second: the
    two studies price alike (the same ``[cost]``, envs and settings)."""
    measured = []

    def once(study):
        if not measured:
            measured.append(pricing(study))
        return measured[0]

    monkeypatch.setattr(collect, "pricing", once)


@pytest.mark.slow  # the report's cost table asks an oracle process
def test_the_report_has_the_choice_the_targets_and_paired_differences(tmp_path, monkeypatch):
    references = _references(str(THESIS / "highway-rl-s0"), str(THESIS / "highway-rl-s1"))
    study = load(SMOKE, [*CHOICE, "evaluation.shield=true", references])
    layout = Layout(tmp_path)
    panels = _panels_listed(monkeypatch)
    _priced_once(monkeypatch)
    _trained(layout, study)
    _finish(study, layout, "validation")
    write_report(study, layout)  # before the choice
    report = (tmp_path / "report.md").read_text()
    assert "- **not made yet**" in report and "Validation scores so far" in report
    assert panels == {"highway-val-dilu.png": {"rl+llm", "rl+placebo", "rl+jsrl", "llm"}}
    confirmation.choose(study, layout)
    study = confirmation.confirmed(study, layout)
    _trained(layout, study)
    _finish(study, layout, "test")
    write_report(study, layout)
    report = (tmp_path / "report.md").read_text()
    assert "## Choice: the screening runs on validation episodes (`val-dilu`)" in report
    assert "- chosen: **rl+jsrl**" in report
    assert "| **rl+jsrl** (chosen) | yes |" in report
    assert "- rl+llm − rl+placebo on the validation episodes: success " in report
    assert "### highway, validation episodes in the `dilu` setting (`val-dilu`" in report
    assert "| arm | seed | success rate [0-1] | success at speed [0-1] | collision" in report
    # The test sections: the chosen arm's three runs, the references, the teacher.
    assert "| rl+jsrl | 2 |" in report and "| rl (thesis) | 1 |" in report
    assert "| rl+llm | 0 |" not in report.split("\n## highway\n")[1]  # only on validation
    assert "| rl+jsrl − rl (thesis) |" in report and "| paired |" in report
    assert "## Targets: the chosen arm, rl+jsrl, on the test episodes" in report
    assert "| success in DiLu's setting | 95% |" in report
    assert "| mean speed [m/s] in DiLu's setting, against the teacher's | 24.00 |" in report
    assert "by the mean (shield) |" in report
    assert "committed runs of another study" in report
    assert "Two arms evaluated on the same held-out episodes are compared paired" in report
    with (tmp_path / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {r["setting"] for r in rows} == {"val-dilu", "train", "dilu"}
    assert {r["success_at_speed"] for r in rows} <= {"0", "1"}
    assert {r["arm"] for r in rows if r["setting"] == "val-dilu"} == {
        "rl+llm", "rl+placebo", "rl+jsrl", "llm"
    }  # fmt: skip
    # A panel per section, each linked from the report: the chosen arm's, the references' and
    # the teacher's on the test episodes.
    tested = {"rl+jsrl", "rl (thesis)", "llm"}
    assert panels == {
        "highway-val-dilu.png": {"rl+llm", "rl+placebo", "rl+jsrl", "llm"},
        **{f"highway-{s}.png": tested for s in ("train", "dilu", "train-shield", "dilu-shield")},
    }
    assert all(f"![metrics](figures/{name})" in report for name in panels)


def test_a_choice_reads_back_what_it_wrote():
    choice = Choice(
        declared={"episodes": 2},
        scores={"rl+llm": {0: 0.5, 1: 0.25}},
        chosen="rl+llm",
        written="2026-01-01T00:00:00+00:00",
        definition=choosing.definition("success"),
        teacher_mean_speed=None,
    )
    assert Choice.from_json(choice.to_json()) == choice
    assert json.loads(choice.to_json())["means"] == {"rl+llm": 0.375}
