"""The phases of a study with a ``[choice]`` between its screening and its test: **choose**
(once every candidate's screening runs and the ``llm`` reference are evaluated on the
validation episodes, score them and write ``choice.json``; never again after) and, from then
on, the study with the chosen arm's **confirmation** runs in its grid (:func:`confirmed`),
which the ``train`` and ``evaluate`` phases then train and test like any other run."""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging

from common.files import write_atomically
from trainer.arms import REFERENCE
from trainer.study import collect, composite
from trainer.study.choice import Choice, best, check_declared, definition, per_seed_scores
from trainer.study.evaluations import eval_done, evaluations
from trainer.study.layout import Layout
from trainer.study.spec import RunSpec, Study, StudyError

log = logging.getLogger(__name__)


def read(study: Study, layout: Layout) -> Choice | None:
    """The study's ``choice.json``, checked against its ``[choice]``; None before the choice
    (or for a study without one)."""
    if study.choice is None or not layout.choice.is_file():
        return None
    try:
        choice = Choice.from_json(layout.choice.read_text(encoding="utf-8"))
    except (OSError, ValueError, TypeError, KeyError) as exc:
        raise StudyError(f"{layout.choice} is unreadable: {exc}") from exc
    check_declared(choice, study.choice, str(layout.choice))
    if choice.chosen not in study.choice.among:
        raise StudyError(f"{layout.choice} chose {choice.chosen!r}, not a candidate of [choice]")
    return choice


def confirmation_runs(study: Study, arm: str) -> list[RunSpec]:
    """The runs of ``arm`` on the ``[choice]``'s ``confirm_seeds``: its screening runs' settings
    (steps, env, options), another seed."""
    if study.choice is None:
        return []
    template = next(r for r in study.screening if r.arm == arm and r.env == study.choice.env)
    return [dataclasses.replace(template, seed=seed) for seed in study.choice.confirm_seeds]


def confirmed(study: Study, layout: Layout) -> Study:
    """``study`` once its choice is made: the chosen arm named and its confirmation runs added
    to the grid; ``study`` itself before the choice or without a ``[choice]``."""
    choice = read(study, layout)
    if choice is None or study.chosen is not None:
        return study
    runs = (*study.runs, *confirmation_runs(study, choice.chosen))
    return dataclasses.replace(study, runs=runs, chosen=choice.chosen)


def choose(study: Study, layout: Layout) -> Choice | None:
    """The choose phase: the choice already written (checked), or, once every candidate's
    screening runs and the reference have their validation episodes, the choice made and
    written to ``choice.json``; None while validations are missing (said on stdout)."""
    spec = study.choice
    if spec is None:
        return None
    made = read(study, layout)
    if made is not None:
        print(f"choice: {made.chosen}, made {made.written} ({layout.choice})", flush=True)
        return made
    needed = [
        ev for ev in evaluations(study, "validation")
        if ev.arm in spec.among or ev.seed is None
    ]  # fmt: skip
    missing = [ev.job for ev in needed if not eval_done(layout.evaluation_dir(ev))]
    if missing:
        print(
            f"choice: waiting for {len(missing)} of {len(needed)} validation evaluations "
            f"({', '.join(missing[:4])}{', ...' if len(missing) > 4 else ''})",
            flush=True,
        )
        return None
    rows = [
        r for r in collect.episodes(study, layout)
        if r["setting"] == spec.tag and r["env"] == spec.env and not r["shield"]
    ]  # fmt: skip
    scores = per_seed_scores(rows, spec.score)
    chosen = best(scores, spec.among, higher_is_better=spec.higher_is_better)
    speed = None
    if spec.score == composite.SUCCESS_AT_SPEED:
        reference = [r for r in rows if r["arm"] == REFERENCE]
        speed = next(iter(composite.teacher_mean_speeds(reference).values()))
    choice = Choice(
        declared=spec.declared(),
        scores={arm: scores[arm] for arm in study.arms if arm in scores},
        chosen=chosen,
        written=dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        definition=definition(spec.score),
        teacher_mean_speed=speed,
    )
    write_atomically(layout.choice, choice.to_json())
    means = choice.means
    ranked = ", ".join(f"{arm} {means[arm]:.3f}" for arm in spec.among)
    print(f"choice: {chosen} by {spec.score} on {spec.tag} ({ranked}); wrote {layout.choice}",
          flush=True)  # fmt: skip
    return choice
