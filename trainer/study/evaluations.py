"""A study's evaluations: every run (and the ``llm`` reference, the teacher driving itself) on
held-out seeded episodes of each setting, with ``[evaluation] shield`` also with the shield, one
``python -m trainer.evaluate`` job each, skipped when done.

A study with a ``[choice]`` (:mod:`trainer.study.choice`) has two kinds: the **validation**
evaluations, every screening run and the reference unshielded on the choice's validation
episodes in its setting (``eval/val-<setting>/``, tagged ``val-<setting>``), and the **test**
evaluations, of the chosen arm's runs (screening and confirmation), the screening runs of the
arms ``[choice] also_test`` names (the teaching study's ``rl+llm`` and ``rl+placebo``, so that
their difference is measured in every test setting), the study's committed reference runs
(:mod:`trainer.study.references`) and the ``llm`` reference; the other screening arms are
reported on their validation figures. A run of the chosen arm that ``also_test`` names too is
tested once. Without a ``[choice]`` every run is tested, and the references beside them.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from trainer.arms import REFERENCE, policy_of
from trainer.launch import Job, run_jobs
from trainer.study import oracles
from trainer.study.layout import Layout, run_done
from trainer.study.spec import Study, StudyError
from trainer.study.teachers import teacher_env

Kind = Literal["validation", "test"]


@dataclass(frozen=True)
class Evaluation:
    """One evaluation job: a run (or the reference) in one setting."""

    setting: str  # the env setting: train (the runs' training EnvConfig) or dilu (the preset)
    name: str  # the run's name, "<env>-llm" ("<env>-llm-<prompt>"), or "ref-<label>-s<seed>"
    env: str
    arm: str  # the run's label (``RunSpec.label``), "llm" ("llm/<prompt>"), a reference's label
    seed: int | None  # the training seed; None for the llm reference
    episodes: int
    prompt: str  # the prompt variant the oracle is asked with
    seed0: int  # episode k is reset(seed=seed0 + k)
    shield: bool = False  # every action through the shield (trainer.evaluate --shield)
    validation: bool = False  # on a [choice]'s validation episodes, not the test episodes
    committed: Path | None = None  # a reference run's committed directory (never trained here)

    @property
    def kind(self) -> Kind:
        return "validation" if self.validation else "test"

    @property
    def tag(self) -> str:
        """Its setting in ``episodes.csv``: ``train``, ``dilu``, or ``val-dilu`` (validation)."""
        return f"val-{self.setting}" if self.validation else self.setting

    @property
    def folder(self) -> str:
        """The folder of its setting under ``eval/``: ``train``, ``train-shield``, ``val-dilu``."""
        return f"{self.tag}-shield" if self.shield else self.tag

    @property
    def job(self) -> str:
        return f"{self.folder}/{self.name}"


def evaluations(study: Study, kind: Kind | None = None) -> list[Evaluation]:
    """Every evaluation of the study (of ``kind`` only, if given): the validation ones of a
    ``[choice]``, then each tested run, reference run and the ``llm`` reference in each setting,
    and with ``[evaluation] shield`` each of those with the shield too."""
    plain = _tests(study)
    if study.shield:
        plain += [dataclasses.replace(ev, shield=True) for ev in plain]
    found = [*_validations(study), *plain]
    return [ev for ev in found if kind is None or ev.kind == kind]


def _llm(study: Study, env: str, setting: str, episodes: int, seed0: int) -> list[Evaluation]:
    found = []
    for variant in study.prompts or (None,):
        name, arm = f"{env}-{REFERENCE}", REFERENCE
        if variant is not None:
            name, arm = f"{name}-{variant}", f"{REFERENCE}/{variant}"
        found.append(Evaluation(setting, name, env, arm, None, episodes, variant or study.prompt,
                                seed0))  # fmt: skip
    return found


def _tests(study: Study) -> list[Evaluation]:
    found = []
    choice = study.choice
    for env in study.envs():
        for setting, episodes in study.settings_of(env).items():
            seed0 = study.eval_seed0(setting)
            for run in (r for r in study.runs if r.env == env):
                if choice is not None and not _tested(study, run.arm):
                    continue  # reported on its validation figures
                prompt = run.prompt or study.prompt
                found.append(Evaluation(setting, run.name, env, run.label, run.seed, episodes,
                                        prompt, seed0))  # fmt: skip
            for reference in (r for r in study.references if r.env == env):
                for committed in reference.runs:
                    found.append(Evaluation(setting, reference.name(committed), env,
                                            reference.label, committed.seed, episodes,
                                            study.prompt, seed0,
                                            committed=committed.path))  # fmt: skip
            if study.reference:
                found += _llm(study, env, setting, episodes, seed0)
    return found


def _tested(study: Study, arm: str) -> bool:
    """Whether a study with a ``[choice]`` tests the runs of ``arm``: the chosen arm's (once
    chosen) and those of ``[choice] also_test``."""
    choice = study.choice
    return arm == study.chosen or (choice is not None and arm in choice.also_test)


def _validations(study: Study) -> list[Evaluation]:
    choice = study.choice
    if choice is None:
        return []
    found = [
        Evaluation(choice.setting, run.name, run.env, run.label, run.seed, choice.episodes,
                   run.prompt or study.prompt, choice.seed0, validation=True)
        for run in study.screening
    ]  # fmt: skip
    if study.reference:
        found += [
            dataclasses.replace(ev, validation=True)
            for ev in _llm(study, choice.env, choice.setting, choice.episodes, choice.seed0)
        ]
    return found


def agreement_oracle(study: Study, ev: Evaluation) -> str:
    """The evaluation oracle ``ev`` asks: ``eval`` (``cache,<teacher>``) for the llm reference,
    the teacher driving, and for every run unless ``[evaluation] agreement = "heuristic"``,
    which sends the trained and committed runs to ``eval-heuristic`` (``cache,heuristic``)."""
    return "eval-heuristic" if study.agreement == "heuristic" and ev.seed is not None else "eval"


def eval_done(folder: Path) -> bool:
    return (folder / "episodes.csv").is_file() and (folder / "results.csv").is_file()


def ready(study: Study, layout: Layout, ev: Evaluation) -> bool:
    """Whether ``ev`` can run: the reference and committed runs always, a run once trained."""
    if ev.seed is None or ev.committed is not None:
        return True
    run = next(r for r in study.runs if r.name == ev.name)
    return run_done(run, layout.run_dir(run))


def _eval_command(study: Study, layout: Layout, ev: Evaluation, url: str) -> list[str]:
    cmd = [
        sys.executable, "-m", "trainer.evaluate", "--episodes", str(ev.episodes),
        "--seed0", str(ev.seed0), "--videos", "0",
        "--batch", str(study.batch), "--oracle-url", url, "--oracle-timeout", "60",
        "--out", str(layout.evaluation_dir(ev)),
    ]  # fmt: skip
    if ev.setting == "dilu":
        cmd += ["--preset", "dilu"]
    if ev.shield:
        cmd.append("--shield")
    training = study.setting_config(ev.env, "train")
    if ev.seed is None:  # the reference: the teacher driving
        cmd += ["--policies", REFERENCE, "--env", ev.env, "--prompt", ev.prompt]
        if ev.setting == "train":
            cmd += ["--env-config", training.to_json()]
        return cmd
    if ev.committed is not None:  # trained elsewhere, maybe in another setting: this study's
        cmd += ["--runs", str(ev.committed), "--policies", _policy(ev.committed)]
        if ev.setting == "train":
            cmd += ["--env-config", training.to_json()]
        return cmd
    run_dir = layout.run_dir(next(r for r in study.runs if r.name == ev.name))
    return [*cmd, "--runs", str(run_dir), "--policies", _policy(run_dir)]


def _policy(run_dir: Path) -> str:
    """The policy ``trainer.evaluate --runs`` groups a finished run into (its config.json's
    arm; for a run started before config.json named it, its shaping's)."""
    path = run_dir / "config.json"
    try:
        return policy_of(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError) as exc:
        raise StudyError(f"{path}: {exc}") from exc


def evaluate(
    study: Study, layout: Layout, parallel: int, refresh: float, kind: Kind | None = None
) -> list[str]:
    """Evaluate every evaluation (of ``kind``, if given) that can run and has not; returns the
    jobs that failed."""
    todo = [
        ev for ev in evaluations(study, kind)
        if not eval_done(layout.evaluation_dir(ev)) and ready(study, layout, ev)
    ]  # fmt: skip
    what = {None: "evaluations", "validation": "validations", "test": "test evaluations"}[kind]
    if not todo:
        if kind is not None:
            waiting = [ev for ev in evaluations(study, kind) if not ready(study, layout, ev)]
            done = sum(eval_done(layout.evaluation_dir(ev)) for ev in evaluations(study, kind))
            print(f"{what}: {done} done, {len(waiting)} waiting for their run", flush=True)
        return []
    # The evaluation's own oracle: the reference driver and every policy's agreement; with
    # [evaluation] agreement = "heuristic", the trained and committed runs ask a heuristic one.
    latency = study.teacher_latency_s
    with teacher_env(study.fake_profile, [latency], layout.oracles) as teachers:
        specs = {"eval": oracles.OracleSpec(f"cache,{study.teacher_link}", teachers[latency])}
        if study.agreement == "heuristic":
            specs["eval-heuristic"] = oracles.OracleSpec("cache,heuristic")
        with oracles.started(specs, layout.oracles) as urls:
            jobs = []
            for ev in todo:
                url = urls[agreement_oracle(study, ev)]
                jobs.append(Job(ev.job, layout.evaluation_dir(ev),
                                _eval_command(study, layout, ev, url)))  # fmt: skip
            return _run(jobs, kind, parallel, refresh, len(todo))


def _run(jobs: list[Job], kind: Kind | None, parallel: int, refresh: float, n: int) -> list[str]:
    """Run the evaluation jobs, a progress line every ``refresh`` seconds; the failed ones."""
    what = {None: "evaluations", "validation": "validations", "test": "test evaluations"}[kind]
    verb = {None: "evaluating", "validation": "validating", "test": "testing"}[kind]

    def render(rows: Sequence[tuple[str, dict[str, Any], str]]) -> str:
        done = sum(state == "done" for _, _, state in rows)
        running = [name for name, _, state in rows if state == "running"]
        return f"{what}: {done}/{len(rows)} done; running {', '.join(running) or '-'}"

    return run_jobs(
        jobs, parallel, refresh=refresh, render=render,
        announce=f"{verb} {n} run(s) x setting(s), {parallel} at a time",
    )  # fmt: skip
