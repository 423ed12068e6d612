"""The phases of the benchmark, each resumable from the work directory.

``bootstrap`` → ``first model`` → ``training`` (with the distiller and the budget pacer) →
``baselines`` (the free-labels surrogate, scored offline; the chain without the distiller,
replayed) → scores. A phase whose output is in the work directory is not run again; training
resumes from its last checkpoint, and the recorded steps after it are dropped.

The benchmark is one ``rl+async`` run of the study's kind, whose training is recorded step by
step: the bootstrap, the first model and the pacer are the study's
(:mod:`trainer.study.async_run`), on the benchmark's own states
(:func:`benchmarks.async_teacher.states.bootstrap_rows`). The work directory has the study's
layout (:class:`trainer.study.asynchronous.AsyncRun`: ``cache/``, the oracle's;
``bootstrap/``, its states, labels and marker; ``distiller/``; ``first_model.json``) and the
benchmark's ``run/`` (the training), ``steps/`` (the recorded steps) and ``replay/``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from benchmarks.async_teacher import record
from fakes import FakeAnthropic
from oracle_service.contract.schemas import PromptVariant
from trainer.client import OracleClient
from trainer.oracle_process import local_oracle
from trainer.study import async_run
from trainer.study.asynchronous import AsyncRun, AsyncSpec

ADMIN_KEY = "bench-admin"
MODEL = "claude-sonnet-5-5"
LINK = "claude"  # the teacher's link: the fake Claude
CHAIN = async_run.chain(LINK)  # cache,surrogate,claude,heuristic
PROMPT: PromptVariant = "full"  # the prompt variant the training asks with (TrainConfig's default)
PACER_POLL_S = 0.5  # [s] between the pacer's looks at the recorded steps


def job(args: argparse.Namespace) -> AsyncRun:
    """The run as the study's driver sees it (its spec checks the settings: StudyError)."""
    spec = AsyncSpec(
        latency_s=args.latency, bootstrap=args.bootstrap, calls=args.calls,
        tranche_every=args.tranche_every, distill_every=args.distill_every,
        min_confidence=args.min_confidence, model=args.model,
    )  # fmt: skip
    return AsyncRun(spec, args.workdir, LINK, f"fake:{args.profile}", args.seed)


@contextlib.contextmanager
def oracle(
    cache_dir: Path, fake: FakeAnthropic, args: argparse.Namespace, surrogate: str | None = None
) -> Iterator[str]:
    """A real oracle process in ``--mode`` on the fake Claude (its log in ``cache_dir``),
    serving the model file ``surrogate`` from the start if given (a resume: the distiller's
    current model); yields its URL."""
    env = {"ORACLE_SURROGATE_PATH": surrogate} if surrogate is not None else {}
    with local_oracle(
        cache_dir, CHAIN,
        ORACLE_CHAIN_MODE=args.mode, ORACLE_ADMIN_KEY=ADMIN_KEY, ANTHROPIC_API_KEY="sk-bench",
        ANTHROPIC_BASE_URL=fake.url, ORACLE_CLAUDE_MODEL=MODEL, ORACLE_LLM_CONCURRENCY="8",
        ORACLE_SURROGATE_MIN_CONFIDENCE=str(args.min_confidence),
        ORACLE_LLM_TIMEOUT=str(max(30.0, 10 * args.latency)), **env,
    ) as url:  # fmt: skip
        yield url


def admin(url: str) -> OracleClient:
    return OracleClient(url, admin_key=ADMIN_KEY, timeout=120.0)


def bootstrap(run: AsyncRun, url: str) -> int:
    """The study's bootstrap (:func:`trainer.study.async_run.bootstrap`) on ``bootstrap``
    states of the benchmark's recipe: labeled by the teacher through ``POST /label`` into
    ``bootstrap/bootstrap.parquet``; skipped when ``bootstrap/bootstrap.json`` says done.
    Returns the ledger's calls after it."""
    observations = run.boot / "observations.parquet"
    if not (run.boot / "bootstrap.json").exists() and not observations.exists():
        import pandas as pd

        from benchmarks.async_teacher.states import bootstrap_rows

        n = run.spec.bootstrap
        print(f"bootstrap: {n} observations labeled by the teacher ...", file=sys.stderr)
        _write_states(observations, pd.DataFrame(bootstrap_rows(n, run.seed)))
    return async_run.bootstrap(run, admin(url), PROMPT)


def _write_states(path: Path, frame: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    frame.to_parquet(tmp, index=False)
    tmp.replace(path)


def first_model(run: AsyncRun, url: str) -> Path:
    """The study's first model (:func:`trainer.study.async_run.first_model`: the distiller's
    first round, on the bootstrap's labels): the model the chain without the distiller keeps
    for the whole run. The benchmark needs one: ``RuntimeError`` when the round swapped none
    in."""
    async_run.first_model(run, url, ADMIN_KEY)
    if async_run.served_model(run) is None:
        state = run.distiller / "state.json"
        raise RuntimeError(f"the distiller's first round swapped no model in: see {state}")
    return sorted((run.distiller / "models").glob("model-*.skops"))[0]


def train(
    run: AsyncRun, url: str, args: argparse.Namespace, bootstrap_calls: int
) -> dict[str, Any]:
    """The 100,000-step DQN run on the async chain, the distiller beside it; resumable."""
    from trainer.checkpoints import checkpoint_steps, usable_checkpoint
    from trainer.train import TrainConfig
    from trainer.train import train as run_training

    work = run.work
    out = work / "run"
    done = out / "progress.json"
    if done.exists() and json.loads(done.read_text()).get("done"):
        return json.loads(done.read_text())
    checkpoint = usable_checkpoint(out) if out.exists() else None
    first_step = checkpoint_steps(checkpoint[0]) if checkpoint is not None else 0
    steps_dir = work / "steps"
    record.resume(steps_dir, first_step)
    log = record.StepLog(steps_dir, first_step, flush_every=args.checkpoint_every)
    client = record.RecordingClient(url, log=log, timeout=30.0)
    config = TrainConfig(
        shaping="oracle", timesteps=args.timesteps, seed=args.seed, out=out, oracle_url=url,
        oracle_timeout=30.0, progress_bar=False, checkpoint_every=args.checkpoint_every,
        prompt=PROMPT,
    )  # fmt: skip
    distiller: contextlib.AbstractContextManager[Any] = contextlib.nullcontext()
    if not args.no_distiller:
        spec = run.spec
        watch = async_run.distiller_command(url, ADMIN_KEY, run.cache, run.distiller,
                                            spec.distill_every, spec.model, run.seed)  # fmt: skip
        watch += ["--watch", "--poll", "5"]
        distiller = async_run.process(
            watch, work / "distiller.log", signal.SIGTERM, async_run.STOP_S
        )
    print(
        f"training {args.timesteps:,} steps on {CHAIN} ({args.mode}) from step {first_step:,}"
        f"{'' if args.no_distiller else ', distiller watching'} ...",
        file=sys.stderr,
    )
    with distiller:
        try:
            with async_run.Pacer(admin(url), lambda: log.step, run.spec, bootstrap_calls,
                                 args.timesteps, pace=args.pace, poll=PACER_POLL_S):  # fmt: skip
                run_training(config, resume=checkpoint is not None, client=client)
        finally:
            log.close()
            keep_queue_counters(work, url, first_step)
    return json.loads(done.read_text())


QUEUE_COUNTS = ("queued", "duplicates", "dropped", "evicted", "asked", "answered")


def keep_queue_counters(work: Path, url: str, first_step: int) -> None:
    """Append this start's queue counters to ``queue-starts.jsonl``: they live in the oracle
    process, which a resume restarts, so only the starts together say what the queue did."""
    try:
        queue = admin(url).budget().get("queue") or {}
    except Exception as exc:  # the oracle gone with the run: its counters with it
        print(f"  the queue's counters are lost with the oracle: {exc}", file=sys.stderr)
        return
    with (work / "queue-starts.jsonl").open("a") as f:
        f.write(json.dumps({"first_step": first_step, "queue": queue}) + "\n")


def queue_counters(work: Path) -> dict[str, Any]:
    """The queue's counters summed over the training's starts (:func:`keep_queue_counters`)."""
    path = work / "queue-starts.jsonl"
    starts = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    total: dict[str, Any] = {name: 0 for name in QUEUE_COUNTS}
    for name in ("failed", "answers", "deferred"):
        total[name] = {}
    for start in starts:
        queue = start["queue"]
        for name in QUEUE_COUNTS:
            total[name] += int(queue.get(name) or 0)
        for name in ("failed", "answers", "deferred"):
            for key, n in (queue.get(name) or {}).items():
                total[name][key] = total[name].get(key, 0) + int(n)
    return {"starts": len(starts), **total}


def replay_fake(args: argparse.Namespace) -> FakeAnthropic:
    """The replay's teacher: the run's, ``--replay-speed`` times faster."""
    from fakes.teacher import PromptTeacher

    if args.replay_speed <= 0:
        raise ValueError(f"--replay-speed must be positive, got {args.replay_speed}")
    return FakeAnthropic(answer=PromptTeacher(args.profile),
                         latency=args.latency / args.replay_speed, seed=args.seed)  # fmt: skip


def replay_clock(times: Any, speed: float) -> Any:
    """When the replay sends each recorded request: the recorded clock with its pauses cut
    (:func:`record.without_pauses`), ``speed`` times faster."""
    return record.without_pauses(times) / speed


def replay(
    run: AsyncRun, fake: FakeAnthropic, frame: Any, model: Path, args: argparse.Namespace,
    bootstrap_calls: int,
) -> Any:  # fmt: skip
    """The chain without the distiller on the same steps: a fresh oracle (its own cache, the
    bootstrap labels in it, the first model kept all run), asked for the recorded requests at
    their recorded times (pauses of the recorded run cut out), with the same budget pace.
    Returns the served actions, one per step; resumable by chunks of ``--checkpoint-every``
    steps.

    ``--replay-speed`` > 1 replays that many times faster; ``fake`` must then answer as much
    faster (its latency divided by it, see :func:`replay_fake`): the queue sees the same
    requests per teacher call and the pace is per step, so only the clock is compressed (the
    lateness, in the replay's seconds, says whether the oracle kept up)."""
    import pandas as pd

    folder = run.work / "replay"
    again = dataclasses.replace(run, work=folder)  # the study's layout, in replay/
    folder.mkdir(exist_ok=True)
    done_rows = record.read(folder / "steps")
    if len(done_rows) >= len(frame):
        return done_rows
    with oracle(again.cache, fake, args) as url:
        client = admin(url)
        states = again.boot / "observations.parquet"
        if not (again.boot / "bootstrap.json").exists() and not states.exists():
            labeled = pd.read_parquet(run.boot / "bootstrap.parquet")
            _write_states(states, labeled.drop(columns=["action", "label", "source", "backend"]))
        async_run.bootstrap(again, client, PROMPT)  # the same states, into the fresh cache
        client.set_backend(CHAIN.split(","), args.min_confidence, surrogate_path=str(model))
        start = len(done_rows)
        log = record.StepLog(folder / "steps", start, flush_every=args.checkpoint_every)
        asker = OracleClient(url, timeout=30.0)
        pacer = async_run.Pacer(client, lambda: log.step, run.spec, bootstrap_calls,
                                args.timesteps, pace=args.pace, poll=PACER_POLL_S)  # fmt: skip
        times = replay_clock(frame["t"].to_numpy(), args.replay_speed)
        print(f"replay: the chain without the distiller, from step {start:,} ...", file=sys.stderr)
        late = Lateness(folder / "lateness.json")
        clock = ReplayClock(times, start, late)
        with pacer:
            for i in range(start, len(frame)):
                clock.wait_for(i)
                body = json.loads(frame["observation"].iloc[i])
                try:
                    log.add(body, asker.recommend(body))
                except Exception:
                    log.add(body, None)
                if (i + 1) % args.checkpoint_every == 0:  # as the step log flushes its rows
                    late.save()
                if i % 10_000 == 0:
                    print(f"  replay: step {i:,}", file=sys.stderr)
        log.close()
        late.save()
    return record.read(folder / "steps")


class ReplayClock:
    """Sends step ``i`` at ``times[i]`` (seconds from the replay's ``start``), each request's
    lateness into ``late``. A stall of over :data:`record.PAUSE_S` between two calls is a pause
    of the replay itself (all its processes stopped, the teacher included): the clock moves on
    by it, as the recorded run's did. A backlog that builds up request by request is lateness,
    however large it grows."""

    def __init__(self, times: Any, start: int, late: Lateness) -> None:
        self.times, self.late = times, late
        self.offset = time.monotonic() - float(times[start])
        self.returned = time.monotonic()  # when the last wait_for returned

    def wait_for(self, i: int) -> None:
        now = time.monotonic()
        wait = float(self.times[i]) + self.offset - now
        stalled = now - self.returned
        if wait < 0 and stalled > record.PAUSE_S:
            paused = min(-wait, stalled)
            self.late.pause(paused)
            self.offset += paused
            wait += paused
        if wait > 0:
            time.sleep(wait)
        self.late.add(-wait)
        self.returned = time.monotonic()


class Lateness:
    """How late the replay sent each request against its recorded time (the replay is a
    controlled comparison only while this stays small beside the teacher's latency), kept in
    ``path`` across resumes: steps, steps over 0.1 s late, the most; and the pauses of the
    replay itself (``scripts/pause_long_runs.sh``: over :data:`record.PAUSE_S` late), which
    move its clock on rather than count as lateness."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.saved = json.loads(path.read_text()) if path.exists() else {}
        self.steps, self.over_100ms, self.max_s = 0, 0, float(self.saved.get("max_s", 0.0))
        self.paused_s = 0.0

    def pause(self, seconds: float) -> None:
        self.paused_s += float(seconds)

    def add(self, late_s: float) -> None:
        late_s = float(late_s)  # a numpy float from the recorded times
        self.steps += 1
        self.over_100ms += int(late_s > 0.1)
        self.max_s = max(self.max_s, late_s)

    def save(self) -> dict[str, float]:
        data = {
            "steps": self.saved.get("steps", 0) + self.steps,
            "over_100ms": self.saved.get("over_100ms", 0) + self.over_100ms,
            "max_s": round(self.max_s, 3),
            "paused_s": round(self.saved.get("paused_s", 0.0) + self.paused_s, 1),
        }
        self.path.write_text(json.dumps(data))
        return data
