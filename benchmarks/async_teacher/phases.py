"""The phases of the benchmark, each resumable from the work directory.

``bootstrap`` → ``first model`` → ``training`` (with the distiller and the budget pacer) →
``baselines`` (the free-labels surrogate, scored offline; the chain without the distiller,
replayed) → scores. A phase whose output is in the work directory is not run again; training
resumes from its last checkpoint, and the recorded steps after it are dropped.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from benchmarks.async_teacher import record
from fakes import FakeAnthropic
from trainer.client import OracleClient
from trainer.oracle_process import local_oracle
from trainer.study import async_run

ROOT = Path(__file__).resolve().parents[2]
ADMIN_KEY = "bench-admin"
MODEL = "claude-sonnet-5-5"
CHAIN = "cache,surrogate,claude,heuristic"


@contextlib.contextmanager
def oracle(cache_dir: Path, fake: FakeAnthropic, args: argparse.Namespace) -> Iterator[str]:
    """A real oracle process in ``--mode`` on the fake Claude (its log in ``cache_dir``);
    yields its URL."""
    with local_oracle(
        cache_dir, CHAIN,
        ORACLE_CHAIN_MODE=args.mode, ORACLE_ADMIN_KEY=ADMIN_KEY, ANTHROPIC_API_KEY="sk-bench",
        ANTHROPIC_BASE_URL=fake.url, ORACLE_CLAUDE_MODEL=MODEL, ORACLE_LLM_CONCURRENCY="8",
        ORACLE_SURROGATE_MIN_CONFIDENCE=str(args.min_confidence),
        ORACLE_LLM_TIMEOUT=str(max(30.0, 10 * args.latency)),
    ) as url:  # fmt: skip
        yield url


def admin(url: str) -> OracleClient:
    return OracleClient(url, admin_key=ADMIN_KEY, timeout=120.0)


def bootstrap(work: Path, url: str, args: argparse.Namespace) -> Path:
    """``--bootstrap`` observations of mixed driving labeled by the teacher (``POST /label``
    with ``backend: claude``), as a dataset file; skipped when it exists."""
    import pandas as pd

    from benchmarks.llm_calls.phases import bootstrap_rows, label
    from surrogate.dataset import COLUMNS

    data = work / "bootstrap.parquet"
    if data.exists():
        return data
    client = admin(url)
    client.set_budget(limit_calls=args.bootstrap)
    print(f"bootstrap: {args.bootstrap} observations labeled by the teacher ...", file=sys.stderr)
    rows = bootstrap_rows(args.bootstrap, args.seed)
    labels = label(client, [json.loads(r["observation"]) for r in rows])
    for row, lab in zip(rows, sorted(labels, key=lambda r: r["index"]), strict=True):
        row.update(action=lab["action"], label=lab["label"], source=lab["source"], backend="claude")
    tmp = data.with_suffix(".tmp")
    pd.DataFrame(rows, columns=list(COLUMNS)).to_parquet(tmp, index=False)
    tmp.replace(data)
    return data


def distiller_command(url: str, cache_dir: Path, work: Path, args: argparse.Namespace) -> list[str]:
    """The study's distiller command (no ``--data``: see there), with this run's settings."""
    return async_run.distiller_command(url, ADMIN_KEY, cache_dir, work / "distiller",
                                       args.distill_every, args.model, args.seed)  # fmt: skip


def first_model(url: str, cache_dir: Path, work: Path, args: argparse.Namespace) -> Path:
    """The distiller's first round (its first model, from the bootstrap labels): the model the
    chain without the distiller keeps for the whole run. On a resume, the distiller's current
    model is put back into the new oracle process."""
    state_path = work / "distiller" / "state.json"
    if not state_path.exists():
        with (work / "distiller.log").open("ab") as log:
            subprocess.run(
                distiller_command(url, cache_dir, work, args),
                cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, check=True,
            )  # fmt: skip
    state = json.loads(state_path.read_text())
    if state.get("serving") is None:
        raise RuntimeError(f"the distiller's first round swapped no model in: see {state_path}")
    serving = Path(state["serving"]["path"])
    client = admin(url)
    if client.backend().get("surrogate_path") != str(serving):
        client.set_backend(CHAIN.split(","), args.min_confidence, surrogate_path=str(serving))
    first = sorted((work / "distiller" / "models").glob("model-*.skops"))[0]
    return first


class Pacer:
    """Raises the call budget by an equal share every ``every`` recorded steps, so that the
    training's calls spread over the first ``pace`` of the run (1.0: all of it; the oracle
    cannot know a run's length, its trainer does)."""

    def __init__(
        self, client: OracleClient, log: record.StepLog, start_calls: int, total: int,
        timesteps: int, every: int, pace: float = 1.0,
    ) -> None:  # fmt: skip
        self.client, self.log = client, log
        self.start_calls, self.total = start_calls, total
        self.per = (total - start_calls) / max(round(pace * timesteps) // every, 1)
        self.every = every
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True, name="budget-pacer")

    def limit(self, step: int) -> int:
        return min(round(self.start_calls + self.per * (step // self.every + 1)), self.total)

    def _run(self) -> None:
        current = -1
        while not self.stop.is_set():
            wanted = self.limit(self.log.step)
            if wanted != current:
                try:
                    self.client.set_budget(limit_calls=wanted)
                    current = wanted
                except Exception as exc:  # the next look tries again
                    print(f"  pacer: PUT /budget failed: {exc}", file=sys.stderr)
            self.stop.wait(0.5)

    def __enter__(self) -> Pacer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=10)


def train(
    work: Path, url: str, cache_dir: Path, args: argparse.Namespace, bootstrap_calls: int
) -> dict[str, Any]:
    """The 100,000-step DQN run on the async chain, the distiller beside it; resumable."""
    from trainer.checkpoints import checkpoint_steps, usable_checkpoint
    from trainer.train import TrainConfig
    from trainer.train import train as run_training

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
    )  # fmt: skip
    distiller = None
    if not args.no_distiller:
        dlog = (work / "distiller.log").open("ab")
        distiller = subprocess.Popen(
            [*distiller_command(url, cache_dir, work, args), "--watch", "--poll", "5"],
            cwd=ROOT, stdout=dlog, stderr=subprocess.STDOUT,
        )  # fmt: skip
    pacer = Pacer(admin(url), log, bootstrap_calls, args.calls, args.timesteps, args.tranche_every,
                  args.pace)  # fmt: skip
    print(
        f"training {args.timesteps:,} steps on {CHAIN} ({args.mode}) from step {first_step:,}"
        f"{'' if distiller is None else ', distiller watching'} ...",
        file=sys.stderr,
    )
    try:
        with pacer:
            run_training(config, resume=checkpoint is not None, client=client)
    finally:
        log.close()
        keep_queue_counters(work, url, first_step)
        if distiller is not None:
            distiller.send_signal(signal.SIGTERM)
            try:
                distiller.wait(timeout=300)
            except subprocess.TimeoutExpired:
                distiller.kill()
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
    work: Path, fake: FakeAnthropic, frame: Any, model: Path, args: argparse.Namespace,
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

    folder = work / "replay"
    folder.mkdir(exist_ok=True)
    cache_dir = folder / "cache"
    done_rows = record.read(folder / "steps")
    if len(done_rows) >= len(frame):
        return done_rows
    with oracle(cache_dir, fake, args) as url:
        client = admin(url)
        if not (folder / "bootstrapped").exists():
            data = pd.read_parquet(work / "bootstrap.parquet")
            client.set_budget(limit_calls=bootstrap_calls)
            from benchmarks.llm_calls.phases import label

            label(client, [json.loads(o) for o in data["observation"]])
            (folder / "bootstrapped").write_text("")
        client.set_backend(CHAIN.split(","), args.min_confidence, surrogate_path=str(model))
        start = len(done_rows)
        log = record.StepLog(folder / "steps", start, flush_every=args.checkpoint_every)
        asker = OracleClient(url, timeout=30.0)
        pacer = Pacer(client, log, bootstrap_calls, args.calls, args.timesteps,
                      args.tranche_every, args.pace)  # fmt: skip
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
