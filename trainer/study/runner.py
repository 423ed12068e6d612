"""Running a study: the training runs on :func:`trainer.launch.run_jobs` (resumable: finished
runs are skipped, unfinished ones continue from their newest checkpoint), each against the
oracle it needs; then the held-out evaluations (:mod:`trainer.study.evaluations`: ``python -m
trainer.evaluate``, one job each, skipped when done). An ``rl+async`` run's job is its driver
(:mod:`trainer.study.async_run`: its own oracle, bootstrap, distiller and budget pace); with a
fake teacher its servers run for the length of each phase (:mod:`trainer.study.teachers`)."""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from trainer.checkpoints import latest_checkpoint
from trainer.launch import Job, run_jobs
from trainer.study import oracles
from trainer.study.asynchronous import ASYNC_JSON, AsyncRun
from trainer.study.evaluations import (
    Evaluation,
    _eval_command,
    eval_done,
    evaluate,
    evaluations,
)
from trainer.study.layout import Layout, run_done
from trainer.study.spec import RunSpec, Study, StudyError
from trainer.study.teachers import teacher_env

__all__ = [  # the evaluations and the layout are their modules', kept here for their callers
    "Evaluation",
    "Layout",
    "_eval_command",
    "async_job",
    "check_same_async",
    "check_same_config",
    "eval_done",
    "evaluate",
    "evaluations",
    "run_done",
    "train",
]

log = logging.getLogger(__name__)

# Fields of config.json that may differ between the starts of one run. ``out`` is where the run
# directory was when it started: the directory checked is the run's wherever it is now (a study
# directory moved, carried to another machine or given as another --out spelling of itself).
VOLATILE = {"oracle_url", "progress_every", "progress_bar", "oracle_api_key", "out"}
# Fields the trainer fills in where the study leaves them None (the teacher of an arm that asks
# no oracle, e.g. the placebo's description): compared only where the study sets them.
FILLED_IN = {"teacher"}


def check_same_config(run: RunSpec, run_dir: Path) -> None:
    """Raise StudyError if ``run_dir`` was started with another configuration than ``run``."""
    path = run_dir / "config.json"
    if not path.is_file():
        return
    try:
        existing = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise StudyError(f"{path} is not valid JSON: {exc}") from exc
    planned = json.loads(json.dumps(run.config(run_dir, None).to_dict(), default=str))
    # Only fields both know: a field added to TrainConfig since (at its default) is no change,
    # and a run started before config.json named its arm, method and teacher has none of them.
    differ = sorted(
        k for k in set(planned) & set(existing)
        if k not in VOLATILE and planned[k] != existing[k]
        and not (k in FILLED_IN and planned[k] is None)
    )  # fmt: skip
    if differ:
        raise StudyError(
            f"run {run_dir} was started with other settings ({', '.join(differ)}) than the "
            "study now asks: give another --out, or remove that run directory to redo it"
        )


def check_same_async(job: AsyncRun, run_dir: Path) -> None:
    """Raise StudyError if the ``rl+async`` run in ``run_dir`` was started with other
    ``[async]`` settings or another teacher than ``job`` (its teacher's URL may change)."""
    path = run_dir / ASYNC_JSON
    if not path.is_file():
        return
    try:
        existing = AsyncRun.from_json(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise StudyError(f"{path} is unreadable: {exc}") from exc
    differ = [
        name
        for name in ("spec", "link", "teacher", "seed")
        if getattr(existing, name) != getattr(job, name)
    ]
    if differ:
        raise StudyError(
            f"run {run_dir} was started with other settings ({', '.join(differ)}: "
            f"{[getattr(existing, n) for n in differ]}) than the study now asks: give another "
            "--out, or remove that run directory and its oracle folder to redo it"
        )


def _status(study: Study, total_steps: int, finished: list[RunSpec]) -> Any:
    """The study's progress line; ``finished`` are the runs done before this start (not jobs)."""
    started = time.monotonic()
    before = sum(run.timesteps for run in finished)

    def render(rows: list[tuple[str, dict[str, Any], str]]) -> str:
        done = len(finished) + sum(state == "done" for _, _, state in rows)
        running = [(n, p) for n, p, state in rows if state == "running"]
        steps = before + sum(min(p.get("timesteps", 0), p.get("total", 0)) for _, p, _ in rows)
        rate = sum(p.get("steps_per_s") or 0 for _, p in running)
        eta = (total_steps - steps) / rate if rate > 0 else None
        eta_text = f"{eta / 3600:.1f} h" if eta is not None else "-"
        lines = [
            f"study {study.name}: {done}/{len(study.runs)} runs done, {len(running)} running, "
            f"{steps:,}/{total_steps:,} steps, {rate:.0f} steps/s, ETA {eta_text}, "
            f"{(time.monotonic() - started) / 60:.0f} min so far"
        ]
        for name, p in running:
            lines.append(
                f"  {name:<28} {p.get('timesteps', 0):>7}/{p.get('total', '?')} steps "
                f"{p.get('steps_per_s', '-')} steps/s"
            )
        return "\n".join(lines)

    return render


def train(
    study: Study,
    layout: Layout,
    parallel: int,
    refresh: float,
    runner: str = "local",
    address: str | None = None,
) -> list[str]:
    """Train every unfinished run of ``study``; returns the names of those that failed.
    ``runner="ray"``: the runs are Ray Tune trials (:mod:`trainer.sweep.jobs`) on the cluster
    at ``address`` (None: a local one), their Tune experiments in ``<out>/tune``."""
    todo: list[tuple[RunSpec, Path]] = []
    for run in study.runs:
        run_dir = layout.run_dir(run)
        check_same_config(run, run_dir)
        if run.definition.asynchronous:
            check_same_async(async_job(study, layout, run, {}), run_dir)
        if not run_done(run, run_dir):
            todo.append((run, run_dir))
    if not todo:
        log.info("all %d training runs are done", len(study.runs))
        return []
    arms = {run.arm for run, _ in todo}
    asking = [run.definition for run, _ in todo if run.definition.asks_oracle]
    latency, async_latency = study.teacher_latency_s, study.async_spec.latency_s
    latencies = set()  # the fake teacher's servers this start needs
    if any(not arm.asynchronous for arm in asking):
        latencies.add(latency)
    if any(arm.asynchronous for arm in asking):
        latencies.add(async_latency)
    with teacher_env(study.fake_profile, latencies, layout.oracles) as teachers:
        surrogate = None
        if any(arm.surrogate for arm in asking):
            surrogate = oracles.prepare_surrogate(study, layout.out, teachers.get(latency))
        specs = oracles.chains(study, surrogate, teachers.get(latency), arms)
        with oracles.started(specs, layout.oracles) as urls:
            jobs = [
                _job(study, layout, run, run_dir, urls, teachers.get(async_latency, {}))
                for run, run_dir in todo
            ]
            total = sum(run.timesteps for run in study.runs)
            todo_names = {run.name for run, _ in todo}
            resumed = sum(latest_checkpoint(job.out) is not None for job in jobs)
            announce = (
                f"study {study.name}: {len(study.runs) - len(todo)} of {len(study.runs)} runs "
                f"already done; training {len(todo)} ({resumed} resumed from a checkpoint), "
                f"{parallel} at a time; logs in {layout.out / 'runs'}/<run>/train.log"
            )
            if runner == "ray":
                from trainer.sweep.jobs import run_jobs_on_tune

                print(f"{announce}; on Ray Tune, its results in {layout.out / 'tune'}", flush=True)
                return run_jobs_on_tune(jobs, layout.out / "tune", parallel, address=address)
            return run_jobs(
                jobs,
                parallel,
                refresh=refresh,
                render=_status(study, total, [r for r in study.runs if r.name not in todo_names]),
                announce=announce,
            )


def async_job(study: Study, layout: Layout, run: RunSpec, teacher: dict[str, str]) -> AsyncRun:
    """What the driver of asynchronous run ``run`` (``rl+async``) is told (its ``async.json``)."""
    return AsyncRun(
        spec=study.async_spec,
        work=layout.async_dir(run).resolve(),
        link=study.teacher_link,
        teacher=study.teacher,
        seed=run.seed,
        teacher_env=teacher,
    )


def _job(
    study: Study,
    layout: Layout,
    run: RunSpec,
    run_dir: Path,
    urls: dict[str, str],
    teacher: dict[str, str],
) -> Job:
    """The job of one run: ``trainer.train`` on the arm's oracle, or for an asynchronous arm
    (``rl+async``) its driver (:mod:`trainer.study.async_run`), which starts the run's own."""
    run_dir.mkdir(parents=True, exist_ok=True)
    planned = run_dir / "planned.json"
    config = run.config(run_dir, urls.get(run.arm))
    planned.write_text(json.dumps(config.to_dict(), indent=2, default=str))
    if run.definition.asynchronous:
        job = async_job(study, layout, run, teacher)
        (run_dir / ASYNC_JSON).write_text(job.to_json())
        cmd = [sys.executable, "-m", "trainer.study.async_run", "--config", str(planned),
               "--async", str(run_dir / ASYNC_JSON)]  # fmt: skip
        return Job(run.name, run_dir, cmd)
    cmd = [sys.executable, "-m", "trainer.train", "--config", str(planned)]
    if latest_checkpoint(run_dir) is not None:
        cmd.append("--resume")
    return Job(run.name, run_dir, cmd)
