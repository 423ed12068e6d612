"""``[choice] also_test``: screening arms tested on the test episodes beside the chosen arm, so
that ``rl+llm − rl+placebo`` (issue 26: how much of the match term's gain is the teacher's
information) is measured in every test setting, with and without the shield, and not on the
validation episodes alone. In process: the evaluations each phase asks for, and the report of
evaluations written by hand."""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from pathlib import Path

import pytest

from oracle_service.contract.schemas import LinkPrice
from tests.helpers.study import episode, write_evaluation
from trainer.study import collect
from trainer.study import report as report_module
from trainer.study.choice import Choice
from trainer.study.confirmation import confirmation_runs, confirmed
from trainer.study.cost import PromptTokens, TeacherModel
from trainer.study.evaluations import evaluations
from trainer.study.layout import Layout
from trainer.study.report import write_report
from trainer.study.spec import StudyError, load

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "studies" / "smoke.toml"
CHOICE = [
    "arms=['rl+llm', 'rl+placebo', 'rl+jsrl']",
    "env.highway.seeds=[0, 1]",
    "env.highway.evaluate={train = 3, dilu = 2}",
    "evaluation.shield=true",
    "choice.episodes=2",
    "choice.seed0=1300000",
    "choice.confirm_seeds=[2]",
    "choice.among=['rl+llm', 'rl+jsrl']",
]
ALSO = "choice.also_test=['rl+placebo', 'rl+llm']"
FOLDERS = {"train", "dilu", "train-shield", "dilu-shield"}


def _chosen(study, arm: str):
    """``study`` once ``arm`` is chosen: its confirmation runs in the grid."""
    return dataclasses.replace(
        study, runs=(*study.runs, *confirmation_runs(study, arm)), chosen=arm
    )


def test_the_arms_also_tested_are_tested_in_every_setting_with_and_without_the_shield():
    study = load(SMOKE, [*CHOICE, ALSO])
    assert study.choice is not None and study.choice.also_test == ("rl+llm", "rl+placebo")
    tested = Counter((ev.arm, ev.seed, ev.folder) for ev in evaluations(study, "test"))
    expected = {(arm, seed, folder) for arm in ("rl+llm", "rl+placebo") for seed in (0, 1)
                for folder in FOLDERS} | {("llm", None, folder) for folder in FOLDERS}  # fmt: skip
    assert set(tested) == expected and set(tested.values()) == {1}
    test = next(ev for ev in evaluations(study, "test") if ev.arm == "rl+placebo")
    assert test.seed0 in (1_000_000, 1_100_000) and not test.validation  # the test episodes
    # Chosen, rl+jsrl's runs join them; chosen, rl+llm's three runs are each tested once.
    jsrl = {(ev.arm, ev.seed) for ev in evaluations(_chosen(study, "rl+jsrl"), "test")}
    assert ("rl+jsrl", 2) in jsrl and ("rl+placebo", 1) in jsrl
    again = evaluations(_chosen(study, "rl+llm"), "test")
    jobs = Counter(ev.job for ev in again)
    assert set(jobs.values()) == {1}
    assert Counter((ev.arm, ev.seed) for ev in again)[("rl+llm", 2)] == len(FOLDERS)
    assert {ev.seed for ev in again if ev.arm == "rl+llm"} == {0, 1, 2}
    # Without also_test: the chosen arm's runs only, as before.
    plain = {ev.arm for ev in evaluations(_chosen(load(SMOKE, CHOICE), "rl+jsrl"), "test")}
    assert plain == {"rl+jsrl", "llm"}


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("choice.also_test=['rl']", r"also_test \['rl'\]: not arms of the study"),
        ("choice.also_test=['rl+llm', 'rl+llm']", "also_test must be a list of distinct arms"),
        ("choice.also_test='rl+llm'", "also_test must be a list of distinct arms"),
    ],
)
def test_a_bad_also_test_is_named(override, message):
    with pytest.raises(StudyError, match=message):
        load(SMOKE, [*CHOICE, ALSO, override])


def test_also_test_is_declared_with_the_choice(tmp_path):
    """A choice.json written before the key existed (or without it) still reads back; one made
    under an also_test refuses a study file whose also_test changed since."""
    plain, also = load(SMOKE, CHOICE), load(SMOKE, [*CHOICE, ALSO])
    assert plain.choice is not None and also.choice is not None
    assert "also_test" not in plain.choice.declared()
    assert also.choice.declared()["also_test"] == ["rl+llm", "rl+placebo"]
    layout = Layout(tmp_path)
    layout.out.mkdir(parents=True, exist_ok=True)
    choice = Choice(also.choice.declared(), {"rl+llm": {0: 0.5}, "rl+jsrl": {0: 0.25}},
                    "rl+llm", "2026-12-24T21:00:00+00:00", "success")  # fmt: skip
    layout.choice.write_text(choice.to_json())
    assert confirmed(also, layout).chosen == "rl+llm"
    with pytest.raises(StudyError, match="also_test"):
        confirmed(plain, layout)


def _finish(study, layout: Layout) -> None:
    """Every test evaluation done: the teacher never crashes, rl+placebo in 2 of 3 episodes,
    rl+llm in 1 of 3 (the same episode seeds for every run)."""
    for ev in evaluations(study, "test"):
        crashes = {"llm": (), "rl+llm": (0,), "rl+placebo": (0, 1)}[ev.arm]
        rows = [
            episode(ev.arm, ev.seed0 + k, env_return=5.0, crashed=k % 3 in crashes,
                    mean_speed=24.0 if ev.arm == "llm" else 22.0)
            for k in range(ev.episodes)
        ]  # fmt: skip
        write_evaluation(layout.evaluation_dir(ev), rows)


def test_the_report_shows_match_minus_placebo_paired_in_every_test_table(tmp_path, monkeypatch):
    study = load(SMOKE, [*CHOICE, ALSO])
    layout = Layout(tmp_path)
    for run in study.runs:
        folder = layout.run_dir(run)
        folder.mkdir(parents=True)
        (folder / "model.zip").write_text("a model")
        progress = {"done": True, "timesteps": run.timesteps, "total": run.timesteps}
        (folder / "progress.json").write_text(json.dumps(progress))
    _finish(study, layout)
    price = LinkPrice(model="m", input=3.0, output=15.0, cache_write=3.75, cache_read=0.3)
    tokens = {("highway", "full"): PromptTokens("highway", 300, 500.0, 10, "full", "test")}
    monkeypatch.setattr(collect, "pricing", lambda _: collect.Pricing(TeacherModel(), price,
                                                                      tokens))  # fmt: skip

    def listing(stats, path: Path, *, title: str) -> Path:  # the panels recorded, not drawn
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")
        return path

    monkeypatch.setattr(report_module, "metric_panels", listing)
    write_report(study, layout)
    report = (tmp_path / "report.md").read_text()
    assert "rl+llm, rl+placebo tested on the test episodes too (`also_test`," in report
    sections = report.split("\n### highway, `")[1:]
    shield = ", with the shield"
    assert [s.split("\n")[0] for s in sections] == [
        "train` setting (3 episodes per run)", f"train` setting{shield} (3 episodes per run)",
        "dilu` setting (2 episodes per run)", f"dilu` setting{shield} (2 episodes per run)",
    ]  # fmt: skip
    for section in sections:
        on = ", with the shield" if "with the shield (" in section.split("\n")[0] else ""
        line = next(x for x in section.split("\n") if x.startswith("- rl+llm − rl+placebo"))
        assert line.startswith(f"- rl+llm − rl+placebo on these test episodes{on}: success +")
        assert line.endswith("; paired)")
        row = next(x for x in section.split("\n") if x.startswith("| rl+llm − rl+placebo |"))
        assert row.endswith("| paired |")
    # In the training setting: 3 episodes, rl+llm crashes in 1, rl+placebo in 2: +33 points.
    assert "- rl+llm − rl+placebo on these test episodes: success +33%" in sections[0]
