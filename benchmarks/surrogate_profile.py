"""Where the CPU of ``POST /recommend/batch`` goes on the surrogate tier: a profile's summary.

The service's real ASGI app (``create_app``, the model loaded from ``--model``, its lifespan
run, so ``gc.freeze()`` too) answers the bodies of :mod:`benchmarks.surrogate_throughput`
(``observations(batch * batches, seed=17, last_action=None)`` in batches of 256) on chain
``surrogate,heuristic`` at threshold 0, called in process with raw ASGI messages, as
:mod:`benchmarks.surrogate_throughput_cpu` calls it. After a warm-up it times ``--passes``
passes over the bodies with ``time.process_time()`` (the figure without a profiler), then the
same passes under ``cProfile`` with ``time.process_time`` as its clock, and writes:

* the CPU per observation, unprofiled and profiled (the profiler's own cost is the difference:
  it weighs on Python calls, not on the C inside numpy, XGBoost or pydantic-core);
* the time in the garbage collector (``gc.callbacks``), which cProfile charges to whatever
  allocated when a collection began;
* the route's stages in the unprofiled passes, each timed by a CPU clock around its function
  (each is called once a batch, so the clocks cost nothing beside it), per observation and as
  shares of the app's CPU;
* the top functions by their own time and by their cumulative time.

The body is read on the event loop's thread here (``OFF_LOOP_BYTES`` raised in the route's
module), not on a worker thread as the server reads a large one, so that the one profiler sees
it: the thread hop is one per batch.

    nice -n 19 .venv/bin/python -m benchmarks.surrogate_profile --model M.skops \\
        --out benchmarks/profiles/surrogate_batch.txt

Without ``--model`` a model is fitted first (3,000 labels, as the HTTP benchmark does);
``--bodies`` reuses an ndjson file of bodies (one JSON body a line) instead of driving
highway-env for new ones.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import gc
import json
import pstats
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import MutableMapping
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
ADMIN = "bench-admin"

#: The route's stages: (what, where the function is, its name there). Each is called once a
#: batch, so a clock around it costs nothing beside the batch.
STAGES: tuple[tuple[str, str, str], ...] = (
    ("the body read: JSON, validation, rows", "oracle_service.http.routers.recommend",
     "read_batch"),
    ("the chain (all of answer_batch)", "oracle_service.domain.chain:AnswerChain",
     "answer_batch"),
    ("  the surrogate link (all of answer_stacked)",
     "oracle_service.links.surrogate:SurrogateLink", "answer_stacked"),
    ("    the features", "oracle_service.domain.features", "features"),
    ("    the prediction", "oracle_service.surrogate_model:SurrogateModel", "predict_proba"),
    ("  the unsafe analysis", "oracle_service.links.safety_arrays", "unsafe_masks"),
    ("the answer's JSON", "oracle_service.domain.batch_answers:BatchAnswers", "json"),
)  # fmt: skip


def _clocked(stages: dict[str, float]) -> list[tuple[Any, str, Any]]:
    """Put a CPU clock around every stage's function (adding to ``stages[what]``); what was
    replaced, to put back with :func:`_restore`."""
    import importlib
    import inspect

    replaced = []
    for what, where, name in STAGES:
        module, _, owner_name = where.partition(":")
        owner: Any = importlib.import_module(module)
        if owner_name:
            owner = getattr(owner, owner_name)
        raw = inspect.getattr_static(owner, name)
        function = raw.__func__ if isinstance(raw, staticmethod) else raw
        stages[what] = 0.0
        wrapper = _clock(function, stages, what)
        setattr(owner, name, staticmethod(wrapper) if isinstance(raw, staticmethod) else wrapper)
        replaced.append((owner, name, raw))
    return replaced


def _clock(function: Any, stages: dict[str, float], what: str) -> Any:
    """``function`` (a coroutine function or not) adding its CPU time to ``stages[what]``."""
    if asyncio.iscoroutinefunction(function):

        async def timed_async(*args: Any, **kwargs: Any) -> Any:
            t0 = time.process_time()
            try:
                return await function(*args, **kwargs)
            finally:
                stages[what] += time.process_time() - t0

        return timed_async

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.process_time()
        try:
            return function(*args, **kwargs)
        finally:
            stages[what] += time.process_time() - t0

    return timed


def _restore(replaced: list[tuple[Any, str, Any]]) -> None:
    for owner, name, raw in replaced:
        setattr(owner, name, raw)


async def _asgi(app: Any, method: str, path: str, body: bytes) -> tuple[int, bytes]:
    """One request to ``app`` by raw ASGI messages: its status and body."""
    scope = {
        "type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": method,
        "scheme": "http", "path": path, "raw_path": path.encode(), "root_path": "",
        "query_string": b"", "server": ("127.0.0.1", 8000), "client": ("127.0.0.1", 50000),
        "headers": [
            (b"host", b"127.0.0.1:8000"), (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()), (b"x-admin-key", ADMIN.encode()),
        ],
    }  # fmt: skip
    sent = False

    async def receive() -> dict[str, Any]:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        await asyncio.Event().wait()  # the client stays: nothing more to receive
        raise RuntimeError("unreachable")

    messages: list[MutableMapping[str, Any]] = []

    async def send(message: MutableMapping[str, Any]) -> None:
        messages.append(message)

    await app(scope, receive, send)
    return messages[0]["status"], b"".join(m.get("body", b"") for m in messages[1:])


class _GcClock:
    """CPU time spent in the garbage collector, from ``gc.callbacks``."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.collections = 0
        self._began = 0.0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._began = time.process_time()
        else:
            self.seconds += time.process_time() - self._began
            self.collections += 1


def profile(model: Path, bodies: list[bytes], passes: int) -> dict[str, Any]:
    """The figures of the module docstring for ``passes`` passes over ``bodies``."""
    from oracle_service.http.app import create_app
    from oracle_service.http.routers import recommend
    from oracle_service.settings import Settings

    recommend.OFF_LOOP_BYTES = 1 << 62  # the body read on this thread
    items = len(json.loads(bodies[0])["items"])
    units = passes * len(bodies) * items
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="bench-surrogate-profile-") as work:
        settings = Settings.model_validate(
            {
                "chain": "surrogate,heuristic",
                "cache_dir": Path(work) / "cache",
                "surrogate_path": model,
                "surrogate_min_confidence": 0.0,
                "admin_key": ADMIN,
            }
        )
        app = create_app(settings)

        async def one_pass() -> None:
            for body in bodies:
                await _asgi(app, "POST", "/recommend/batch", body)

        async def run() -> None:
            async with app.router.lifespan_context(app):
                for body in bodies:  # warm up, and check who answers
                    status, answer = await _asgi(app, "POST", "/recommend/batch", body)
                    sources = {item["source"] for item in json.loads(answer)["items"]}
                    if status != 200 or sources != {"surrogate"}:
                        raise RuntimeError(f"{status}, answered by {sources}: {answer[:200]!r}")
                current = app.state.chain.links["surrogate"].current
                out["model"] = f"{current.model_id}, {current.size_bytes / 1e6:.2f} MB"
                clock = _GcClock()
                stages: dict[str, float] = {}
                replaced = _clocked(stages)
                gc.callbacks.append(clock)
                t0 = time.process_time()
                for _ in range(passes):
                    await one_pass()
                spent = time.process_time() - t0
                gc.callbacks.remove(clock)
                _restore(replaced)
                out["cpu_us_per_obs"] = spent / units * 1e6
                out["stages_us_per_obs"] = {k: v / units * 1e6 for k, v in stages.items()}
                out["gc_us_per_obs"] = clock.seconds / units * 1e6
                out["gc_collections_per_batch"] = clock.collections / (passes * len(bodies))
                profiler = cProfile.Profile(time.process_time)
                t0 = time.process_time()
                profiler.enable()
                for _ in range(passes):
                    await one_pass()
                profiler.disable()
                out["profiled_cpu_us_per_obs"] = (time.process_time() - t0) / units * 1e6
                out["stats"] = pstats.Stats(profiler)

        asyncio.run(run())
    return out


def summary(figures: dict[str, Any], command: str, passes: int, observations: int) -> str:
    """The profile's summary as text (what ``--out`` holds)."""
    stats: pstats.Stats = figures["stats"]
    table: dict[Any, Any] = stats.stats  # type: ignore[attr-defined]
    total = sum(entry[2] for entry in table.values())  # every function's own time: the app's CPU
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    lines = [
        "Profile of POST /recommend/batch on the surrogate tier (benchmarks/surrogate_profile.py)",
        f"command: {command}",
        f"date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; commit {commit or '?'}"
        " (and the working tree's edits)",
        f"{passes} passes over {observations} observations (batches of 256), chain"
        " surrogate,heuristic at threshold 0, in process through the ASGI app;"
        f" model {figures['model']}",
        f"CPU per observation: {figures['cpu_us_per_obs']:.1f} us unprofiled,"
        f" {figures['profiled_cpu_us_per_obs']:.1f} us under cProfile;"
        f" in the garbage collector {figures['gc_us_per_obs']:.1f} us"
        f" ({figures['gc_collections_per_batch']:.1f} collections a batch, unprofiled)",
        "",
        "Stages, unprofiled (CPU per observation, share of the app's; a clock around each"
        " stage's function, called once a batch):",
    ]
    cpu = figures["cpu_us_per_obs"]
    for what, us in figures["stages_us_per_obs"].items():
        lines.append(f"  {us:6.2f} us {100 * us / cpu:5.1f}%  {what}")
    named = sum(
        us
        for (what, _, _), us in zip(STAGES, figures["stages_us_per_obs"].values(), strict=True)
        if not what.startswith(" ")
    )
    lines.append(
        f"  {cpu - named:6.2f} us {100 * (cpu - named) / cpu:5.1f}%  the rest: Starlette and"
        " FastAPI, the middleware, ASGI, the route's own lines"
    )

    def top(key: int, title: str) -> None:
        ranked = sorted(table.items(), key=lambda kv: kv[1][key], reverse=True)[:25]
        lines.extend(["", title, "   self    cum   calls  function"])
        for (file, line, function), entry in ranked:
            where = f"{Path(file).parent.name}/{Path(file).name}:{line}" if line else file
            lines.append(
                f"  {100 * entry[2] / total:5.1f}% {100 * entry[3] / total:5.1f}%"
                f" {entry[1]:7d}  {function} ({where})"
            )

    top(2, "Top 25 functions by their own time (share of the app's profiled CPU):")
    top(3, "Top 25 functions by cumulative time:")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=None, help="a surrogate model file")
    parser.add_argument("--samples", type=int, default=3000, help="labels to fit one on")
    parser.add_argument("--bodies", type=Path, default=None, help="an ndjson file of bodies")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--batches", type=int, default=8, help="distinct batch bodies cycled")
    parser.add_argument("--passes", type=int, default=20, help="passes over the bodies")
    parser.add_argument("--out", type=Path, default=None, help="also write the summary here")
    args = parser.parse_args(argv)
    command = shlex.join(["python", "-m", "benchmarks.surrogate_profile", *sys.argv[1:]])
    with tempfile.TemporaryDirectory(prefix="bench-surrogate-profile-") as work:
        from benchmarks.surrogate_throughput import make_model

        fit = argparse.Namespace(model=args.model, data=None, samples=args.samples)
        model = make_model(fit, Path(work)).resolve()
        if args.bodies is not None:
            bodies = [line.encode() for line in args.bodies.read_text().splitlines() if line]
        else:
            from benchmarks._util import observations

            items = observations(args.batch * args.batches, seed=17, last_action=None)
            bodies = [
                json.dumps({"items": items[i * args.batch : (i + 1) * args.batch]}).encode()
                for i in range(args.batches)
            ]
        figures = profile(model, bodies, args.passes)
    observations_ = sum(len(json.loads(b)["items"]) for b in bodies)
    text = summary(figures, command, args.passes, observations_)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
