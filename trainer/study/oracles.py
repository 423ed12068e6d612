"""The oracles of a study, one per chain, each with its own cache directory, and the
surrogate of the arms whose chain has one (``rl+surrogate``: labeled by the teacher, fitted,
its threshold read).

An arm's oracle must not be warmed by another arm's questions, and the evaluation must not
warm a trained arm's cache (nor be answered from one), so each gets its own
``<out>/oracles/<name>/`` directory: one per arm that asks an oracle, with the arm's chain
(:class:`trainer.arms.Arm`: ``rl+llm`` ``cache,<teacher>``, ``rl+surrogate``
``cache,surrogate,<teacher>``, ...), ``labels`` (the surrogate's teacher labels) and ``eval``
(``cache,<teacher>``: the reference driver and the agreement of every policy). Every run of an
asynchronous arm (``rl+async``) has its own, started by its driver
(:mod:`trainer.study.async_run`), in ``<out>/oracles/<run>/``. With a fake teacher
(:mod:`trainer.study.teachers`) ``<teacher>`` is the ``claude`` link, pointed at the fake's
server.
"""

from __future__ import annotations

import contextlib
import json
import logging
import subprocess
import sys
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from trainer.oracle_process import local_oracle
from trainer.study.spec import Study, StudyError

log = logging.getLogger(__name__)

#: What ``python -m surrogate.fit`` writes in its ``--report`` folder: the served model's
#: recommended threshold, ``{"threshold": <number or null>, "summary": ...}``.
RECOMMENDATION = "recommendation.json"


@dataclass(frozen=True)
class OracleSpec:
    chain: str
    env: dict[str, str] = field(default_factory=dict)  # ORACLE_* settings


def chains(
    study: Study,
    surrogate: Surrogate | None,
    teacher: Mapping[str, str] | None = None,
    arms: set[str] | None = None,
) -> dict[str, OracleSpec]:
    """The oracle each trained arm that asks one needs (arm -> spec: its chain with the
    study's teacher link, its settings); ``teacher``: the settings that reach the study's
    teacher (a fake teacher's URL and key); ``arms``: only these (the arms of the runs still to
    train; None: every arm of the study). An asynchronous arm's runs start their own
    (:mod:`trainer.study.async_run`)."""
    specs = {}
    link, env = study.teacher_link, dict(teacher or {})
    wanted = {run.arm for run in study.runs} if arms is None else arms
    for name in (a for a in study.arms if a in wanted):
        arm = study.arm(name)
        chain = arm.chain_for(link)
        if chain is None or arm.asynchronous:
            continue
        settings = dict(arm.oracle)
        if arm.surrogate:
            if surrogate is None:
                raise StudyError(f"the {name} arm needs its surrogate prepared first")
            settings["ORACLE_SURROGATE_PATH"] = str(surrogate.path.resolve())
            settings["ORACLE_SURROGATE_MIN_CONFIDENCE"] = f"{surrogate.min_confidence:g}"
        specs[name] = OracleSpec(chain, {**settings, **env})
    return specs


@contextlib.contextmanager
def started(specs: Mapping[str, OracleSpec], root: Path) -> Iterator[dict[str, str]]:
    """Start every oracle of ``specs`` on a free loopback port, with its cache in
    ``root/<name>``; yields name -> URL; stops them all on exit."""
    with contextlib.ExitStack() as stack:
        urls = {}
        for name, spec in specs.items():
            cache = root / name.replace("+", "-")
            urls[name] = stack.enter_context(local_oracle(cache, spec.chain, **spec.env))
            log.info("oracle %s: %s on %s (cache %s)", name, spec.chain, urls[name], cache)
        yield urls


@dataclass(frozen=True)
class Surrogate:
    path: Path  # model.skops
    min_confidence: float  # the threshold it is served at
    threshold_origin: str  # "recommended by its fit report" or "set in the study file"
    labels: int  # teacher labels it was fitted on (each one teacher call at most)


def _run(cmd: list[str], log_path: Path, what: str) -> None:
    log.info("%s: %s (log %s)", what, " ".join(cmd[2:]), log_path)
    with log_path.open("ab") as out:
        code = subprocess.call(cmd, stdout=out, stderr=subprocess.STDOUT)
    if code != 0:
        tail = log_path.read_text(errors="replace")[-1500:]
        raise StudyError(f"{what} failed (exit {code}); end of {log_path}:\n{tail}")


def recommended_threshold(report: Path, model: Path) -> float | None:
    """The threshold the fit report ``report`` of ``model`` recommends (None: it recommends
    none), from the file ``surrogate.fit`` writes there."""
    path = report / RECOMMENDATION
    try:
        threshold = json.loads(path.read_text(encoding="utf-8"))["threshold"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise StudyError(
            f"cannot read the surrogate's recommended threshold from {path} ({exc}): delete "
            f"{model} to fit it again (surrogate.fit writes that file), or set [surrogate] "
            "min_confidence in the study file"
        ) from None
    if threshold is not None and not (isinstance(threshold, int | float) and 0 <= threshold <= 1):
        raise StudyError(f"{path}: threshold must be a number in [0, 1] or null, got {threshold!r}")
    return None if threshold is None else float(threshold)


def prepare_surrogate(
    study: Study, out: Path, teacher: Mapping[str, str] | None = None
) -> Surrogate:
    """Label ``study.surrogate.labels`` observations with the teacher (``surrogate.dataset``,
    resumable; ``teacher``: the settings that reach it), fit the surrogate (``surrogate.fit``)
    and read its served threshold. Each step is skipped when its output exists."""
    spec = study.surrogate
    folder = out / "surrogate"
    folder.mkdir(parents=True, exist_ok=True)
    data, model = folder / "labels.parquet", folder / "model.skops"
    if not data.exists():
        labels = OracleSpec(f"cache,{study.teacher_link}", dict(teacher or {}))
        with started({"labels": labels}, out / "oracles") as urls:
            _run(
                [
                    sys.executable,
                    "-m",
                    "surrogate.dataset",
                    "--samples",
                    str(spec.labels),
                    "--seed",
                    str(spec.seed),
                    "--backend",
                    study.teacher_link,
                    "--out",
                    str(data),
                    "--oracle-url",
                    urls["labels"],
                    "--workers",
                    "1",
                    # Chunks of 5 episodes (up to 200 observations): the labeling stops within
                    # one small chunk of the labels asked for (the data is the same).
                    "--chunk-episodes",
                    "5",
                    "--quiet",
                ],
                folder / "dataset.log",
                "labeling the surrogate's data",
            )
    if not model.exists():
        _run(
            [
                sys.executable,
                "-m",
                "surrogate.fit",
                "--data",
                str(data),
                "--features",
                "scene",
                "--preprocessing",
                spec.preprocessing,
                "--model",
                spec.model,
                "--out",
                str(model),
                "--report",
                str(folder / "report"),
                "--tsne-rows",
                "0",
                "--seed",
                str(spec.seed),
            ],
            folder / "fit.log",
            "fitting the surrogate",
        )
    if spec.min_confidence != "recommended":
        return Surrogate(model, float(spec.min_confidence), "set in the study file", spec.labels)
    threshold = recommended_threshold(folder / "report", model)
    if threshold is None:
        raise StudyError(
            f"the surrogate's fit report ({folder / 'report'}) recommends no threshold "
            "(its coverage target was not reached): set [surrogate] min_confidence in the "
            "study file, or fit on more labels"
        )
    return Surrogate(model, threshold, "recommended by its fit report", spec.labels)
