"""``python -m trainer.study.async_run``: one ``rl+async`` run of a study, with its own oracle.

    python -m trainer.study.async_run --config <run>/planned.json --async <run>/async.json

The study starts it as the run's job (``trainer.launch``'s scheduler, its output in
``<run>/train.log``). It keeps every part of the run to itself, in ``work`` (``async.json``;
the study uses ``<out>/oracles/<run>/``):

1. **oracle**: ``python -m oracle_service`` with chain ``cache,surrogate,<teacher>,heuristic``
   in async mode (:data:`CHAIN`), its cache, ledger and distillation log in ``work/cache``;
2. **bootstrap** (``work/bootstrap/``): ``bootstrap`` observations of mixed driving
   (``python -m surrogate.dataset``, labeled for free by its own heuristic oracle: only the
   observations are used), then labeled by the teacher through the run's oracle
   (``POST /label``, under a budget of ``bootstrap`` calls) into ``bootstrap.parquet``;
   ``bootstrap.json`` marks it done with the ledger's calls;
3. **first model**: one round of the distiller (``python -m surrogate.distill``, its files in
   ``work/distiller/``) fits a surrogate on the bootstrap and swaps it in if it beats the best
   constant answer; ``first_model.json`` marks it done;
4. **training**: ``python -m trainer.train --config planned.json`` (``--resume`` from a
   checkpoint), pointed at the run's oracle, with the distiller following the log (``--watch``,
   a round per ``distill_every`` new labels, or on at least a fifth of that many whenever the
   budget is spent: the distiller's default since 2026-12-24) and the call budget raised by an
   equal share every ``tranche_every`` steps of the run's ``progress.json`` up to ``calls``
   (:class:`Pacer`);
5. **ledger**: the budget is closed (nothing new is asked; calls in flight finish) and
   ``<run>/teacher_calls.json`` written: the oracle's ``GET /budget`` (calls, tokens, spend,
   the queue) with the bootstrap's share, and the distiller's decisions.

Every step is resumable: a rerun skips what its marker says is done, the oracle reloads the
distiller's served model, the trainer resumes from its newest checkpoint, the distiller from its
``state.json``. The oracle, the distiller and the trainer end with this process (even by
SIGKILL); SIGINT or SIGTERM stop the trainer cleanly (it saves its model) first.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from common.files import replacing, write_atomically
from trainer.arms import ARMS
from trainer.checkpoints import latest_checkpoint
from trainer.client import OracleClient
from trainer.config import TrainConfig
from trainer.errors import OracleRejected, TrainerError
from trainer.launch import die_with_parent, is_done, read_progress
from trainer.oracle_process import local_oracle
from trainer.study.asynchronous import TEACHER_CALLS, AsyncRun, AsyncSpec
from trainer.study.errors import StudyError

log = logging.getLogger(__name__)

POLL_S = 1.0  # [s] between looks at progress.json (pacer) and at a label job
DRAIN_S = 120.0  # [s] at most, for the calls in flight to settle at the end
STOP_S = 180.0  # [s] for the distiller to end its round (a fit) after SIGTERM


ARM = ARMS["rl+async"]  # its chain and its oracle's mode


def chain(link: str) -> str:
    """``cache,surrogate,<link>,heuristic``: the arm's chain with the teacher's link."""
    return str(ARM.chain_for(link))


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _write_json(path: Path, data: dict[str, Any]) -> None:
    write_atomically(path, json.dumps(data, indent=2, default=str))


def _call(cmd: list[str], log_path: Path, what: str) -> None:
    log.info("%s: %s (log %s)", what, " ".join(cmd[2:]), log_path)
    with log_path.open("ab") as out:
        code = subprocess.call(
            cmd, stdout=out, stderr=subprocess.STDOUT, preexec_fn=die_with_parent
        )
    if code != 0:
        tail = log_path.read_text(errors="replace")[-1500:]
        raise StudyError(f"{what} failed (exit {code}); end of {log_path}:\n{tail}")


def served_model(job: AsyncRun) -> str | None:
    """The model the distiller serves now (its ``state.json``), if its file is there."""
    state = _read_json(job.distiller / "state.json") or {}
    path = (state.get("serving") or {}).get("path")
    return path if path and Path(path).is_file() else None


def oracle_settings(job: AsyncRun, admin_key: str) -> dict[str, str]:
    settings = {
        **ARM.oracle,  # ORACLE_CHAIN_MODE=async
        "ORACLE_ADMIN_KEY": admin_key,
        "ORACLE_SURROGATE_MIN_CONFIDENCE": f"{job.spec.min_confidence:g}",
        # A slow teacher answers in the background; give each call room beyond its latency.
        "ORACLE_LLM_TIMEOUT": f"{max(30.0, 10 * job.spec.latency_s):g}",
        **job.teacher_env,
    }
    model = served_model(job)
    if model is not None:  # a restart: the distiller's current model, not the first
        settings["ORACLE_SURROGATE_PATH"] = model
    return settings


def bootstrap(job: AsyncRun, admin: OracleClient, prompt: str) -> int:
    """The bootstrap labels (skipped when ``bootstrap.json`` says done); returns the ledger's
    calls after it, the start of the training's budget.

    The observations are ``observations.parquet`` in ``job.boot``, simulated first where it is
    not there; one written there before (``surrogate.dataset``'s columns, an ``observation``
    JSON text a row: the benchmark of the asynchronous teacher puts its own states there) is
    labeled as it is, its first ``bootstrap`` rows."""
    marker = job.boot / "bootstrap.json"
    if (done := _read_json(marker)) is not None:
        log.info("bootstrap: done before (%d teacher calls); not redone", done["calls"])
        return int(done["calls"])
    import pandas as pd

    n = job.spec.bootstrap
    job.boot.mkdir(parents=True, exist_ok=True)
    observations = job.boot / "observations.parquet"
    if not observations.exists():
        # Chunks of about n/20 episodes (each up to 40 decisions): a small bootstrap simulates
        # a few episodes, not the default chunk of 25.
        _call([sys.executable, "-m", "surrogate.dataset", "--samples", str(n), "--seed",
               str(job.seed), "--out", str(observations), "--workers", "1", "--quiet",
               "--chunk-episodes", str(max(1, -(-n // 20)))],
              job.boot / "dataset.log", "bootstrap observations")  # fmt: skip
    frame = pd.read_parquet(observations).iloc[:n].reset_index(drop=True)
    bodies = [{**json.loads(text), "prompt": prompt} for text in frame["observation"]]
    admin.set_budget(limit_calls=n)  # the bootstrap's share of the calls; nothing else asks yet
    job_file = job.boot / "label-job.json"
    job_id = (_read_json(job_file) or {}).get("job_id")
    if job_id is not None:
        try:
            admin.label_status(job_id)  # a persisted job resumes in the restarted oracle
        except OracleRejected:
            job_id = None
    if job_id is None:
        job_id = admin.label(bodies, backend=job.link)["job_id"]
        _write_json(job_file, {"job_id": job_id})
    log.info("bootstrap: %d observations labeled by the teacher (label job %s)", n, job_id)
    while (status := admin.label_status(job_id))["state"] == "running":
        time.sleep(POLL_S)
    if status["state"] != "done":
        raise StudyError(f"the bootstrap's label job {job_id} ended {status['state']}: {status}")
    labels = {int(r["index"]): r for r in admin.label_results(job_id)}
    if len(labels) < n:
        log.warning("bootstrap: %d of %d observations came back unlabeled (the teacher failed "
                    "on them); fitting on the others", n - len(labels), n)  # fmt: skip
    frame = frame.iloc[sorted(labels)].reset_index(drop=True)
    picked = [labels[i] for i in sorted(labels)]
    frame["observation"] = [json.dumps(bodies[i]) for i in sorted(labels)]
    frame["action"] = [int(r["action"]) for r in picked]
    frame["label"] = [r["label"] for r in picked]
    frame["source"] = [r["source"] for r in picked]
    frame["backend"] = job.link
    with replacing(job.boot / "bootstrap.parquet") as tmp:
        frame.to_parquet(tmp, index=False)
    calls = int(admin.budget()["calls"])
    _write_json(marker, {"calls": calls, "labels": len(frame), "asked": n, "job_id": job_id})
    return calls


def distiller_command(
    url: str, admin_key: str, cache_dir: Path, out_dir: Path, every: int, model: str, seed: int
) -> list[str]:
    """The distiller (``python -m surrogate.distill``) of the oracle at ``url``: one round, or,
    with ``--watch`` added, the running worker. No ``--data``: the bootstrap's labels are in the
    distillation log already (the teacher was asked through this oracle). As a warm-start dataset
    too they would hold out nothing in the first round: a label whose observation the dataset
    holds is never held out."""
    return [
        sys.executable, "-m", "surrogate.distill", "--oracle-url", url, "--admin-key", admin_key,
        "--cache-dir", str(cache_dir), "--out-dir", str(out_dir), "--every", str(every),
        "--model", model, "--seed", str(seed),
    ]  # fmt: skip


def _distiller(job: AsyncRun, url: str, admin_key: str, every: int) -> list[str]:
    return distiller_command(url, admin_key, job.cache, job.distiller, every, job.spec.model,
                             job.seed)  # fmt: skip


def first_model(job: AsyncRun, url: str, admin_key: str) -> None:
    """One distiller round on the bootstrap's labels (skipped when ``first_model.json`` says
    done). It swaps its model in only if it is not worse than the best constant answer; without
    one the heuristic stands in until a later round swaps one in."""
    marker = job.work / "first_model.json"
    if marker.exists():
        return
    # A round on every label the teacher has logged (the bootstrap's; its holdout a fifth).
    logged = job.cache / "distill" / "llm-answers.jsonl"
    lines = logged.read_bytes().count(b"\n") if logged.exists() else 0
    every = max(2, lines)
    _call(_distiller(job, url, admin_key, every), job.work / "distiller.log",
          "the distiller's first round")  # fmt: skip
    serving = served_model(job)
    log.info("first model: %s", serving or "none swapped in (the heuristic stands in)")
    _write_json(marker, {"serving": serving, "every": every})


class Pacer:
    """Raises the oracle's call budget as the run advances (:meth:`AsyncSpec.tranche_limit`,
    over the first ``pace`` of the run); never lowers it.

    ``steps`` says where the run is: a run directory (the steps of its ``progress.json``, as
    the study's runs are paced) or a function returning the step (the benchmark of the
    asynchronous teacher counts the requests it records)."""

    def __init__(
        self, admin: OracleClient, steps: Path | Callable[[], int], spec: AsyncSpec, start: int,
        timesteps: int, *, pace: float = 1.0, poll: float = POLL_S,
    ) -> None:  # fmt: skip
        self.admin, self.spec = admin, spec
        self.steps = _progress_steps(steps) if isinstance(steps, Path) else steps
        self.start, self.timesteps, self.pace, self.poll = start, timesteps, pace, poll
        spec.tranche_limit(0, start, timesteps, pace)  # a pace out of (0, 1]: ValueError now
        self.limit = int(admin.budget().get("limit_calls") or 0)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True, name="budget-pacer")

    def step(self) -> None:
        limit = self.spec.tranche_limit(self.steps(), self.start, self.timesteps, self.pace)
        wanted = max(self.limit, limit)
        if wanted != self.limit:
            self.admin.set_budget(limit_calls=wanted)
            self.limit = wanted

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                self.step()
            except Exception as exc:  # the next look tries again
                log.warning("pacer: PUT /budget failed: %s", exc)
            self.stop.wait(self.poll)

    def __enter__(self) -> Pacer:
        self.step()  # the first tranche before the first step
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=10)


def _progress_steps(run_dir: Path) -> Callable[[], int]:
    """The steps done of the run in ``run_dir``, from its ``progress.json`` (0 before any)."""
    return lambda: int(read_progress(run_dir).get("timesteps", 0))


@contextlib.contextmanager
def process(cmd: list[str], log_path: Path, stop_signal: int, wait: float) -> Iterator[Any]:
    """``cmd`` running while in the block (ending with this process); on exit ``stop_signal``,
    then SIGKILL after ``wait`` seconds."""
    with log_path.open("ab") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT,
                                preexec_fn=die_with_parent)  # fmt: skip
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(stop_signal)
            try:
                proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def train(config: TrainConfig, planned: Path) -> int:
    """``trainer.train`` on ``planned`` (resuming from a checkpoint); its output is ours."""
    cmd = [sys.executable, "-m", "trainer.train", "--config", str(planned)]
    if latest_checkpoint(config.run_dir) is not None:
        cmd.append("--resume")
    trainer = subprocess.Popen(cmd, preexec_fn=die_with_parent)
    try:
        return trainer.wait()
    except KeyboardInterrupt:
        trainer.send_signal(signal.SIGINT)  # it saves its model
        try:
            trainer.wait(timeout=STOP_S)
        except subprocess.TimeoutExpired:
            trainer.kill()
        raise


def close_ledger(admin: OracleClient) -> dict[str, Any]:
    """Let nothing new be asked, wait for the calls in flight to settle; the final budget."""
    budget = admin.budget()
    admin.set_budget(limit_calls=int(budget["calls"]) + int(budget["reserved_calls"]))
    deadline = time.monotonic() + DRAIN_S
    while time.monotonic() < deadline:
        budget = admin.budget()
        queue = budget.get("queue") or {}
        if budget["reserved_calls"] == 0 and queue.get("in_flight", 0) == 0:
            break
        time.sleep(POLL_S)
    return budget


def ledger_record(job: AsyncRun, budget: dict[str, Any], start: int) -> dict[str, Any]:
    decisions = []
    path = job.distiller / "decisions.jsonl"
    if path.exists():
        decisions = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return {
        "teacher": job.teacher,
        "link": job.link,
        "latency_s": job.spec.latency_s if job.teacher.startswith("fake:") else None,
        "budget_calls": job.spec.calls,
        "calls": int(budget["calls"]),  # the ledger's: every request sent, failed ones included
        "bootstrap_calls": start,
        "training_calls": int(budget["calls"]) - start,
        "refused": budget.get("refused"),
        "spent_usd": budget.get("spent_usd"),
        "tokens": budget.get("tokens"),
        "queue": budget.get("queue"),
        "distiller": {
            "rounds": len(decisions),
            "decisions": dict(Counter(str(d.get("decision")) for d in decisions)),
            "serving": served_model(job),
        },
    }


def run(config: TrainConfig, job: AsyncRun, planned: Path) -> int:
    run_dir = config.run_dir
    admin_key = secrets.token_hex(16)  # this start's; the distiller gets it on its command line
    job.work.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        url = stack.enter_context(
            local_oracle(job.cache, chain(job.link), **oracle_settings(job, admin_key))
        )
        admin = stack.enter_context(OracleClient(url, admin_key=admin_key, timeout=60.0))
        log.info("run %s: its oracle %s (%s, async; cache %s)", run_dir.name, url,
                 chain(job.link), job.cache)  # fmt: skip
        start = bootstrap(job, admin, config.prompt)
        first_model(job, url, admin_key)
        if not is_done(run_dir):
            config.oracle_url = url
            _write_json(planned, config.to_dict())
            watch = [*_distiller(job, url, admin_key, job.spec.distill_every), "--watch",
                     "--poll", "2"]  # fmt: skip
            # The distiller stops with the training, before the ledger is closed: a closed budget
            # is a spent one, and a round then would change nothing but race the record.
            with (
                process(watch, job.work / "distiller.log", signal.SIGTERM, STOP_S),
                Pacer(admin, run_dir, job.spec, start, config.timesteps),
            ):
                code = train(config, planned)
            if code != 0:
                log.error("the trainer ended with exit code %d", code)
                return code
        budget = close_ledger(admin)
        record = ledger_record(job, budget, start)
        _write_json(run_dir / TEACHER_CALLS, record)
        log.info("teacher calls: %d of %d (bootstrap %d); distiller rounds %d", record["calls"],
                 job.spec.calls, start, record["distiller"]["rounds"])  # fmt: skip
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trainer.study.async_run",
                                     description=(__doc__ or "").split("\n\n")[0])  # fmt: skip
    parser.add_argument("--config", type=Path, required=True, help="the run's planned.json")
    parser.add_argument("--async", dest="job", type=Path, required=True, help="its async.json")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        config = TrainConfig.from_dict(json.loads(args.config.read_text(encoding="utf-8")))
        job = AsyncRun.from_json(args.job.read_text(encoding="utf-8"))
    except (OSError, ValueError, TypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        return run(config, job, args.config)
    except KeyboardInterrupt:
        return 130
    except (StudyError, TrainerError, RuntimeError) as exc:  # RuntimeError: an oracle's start
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
