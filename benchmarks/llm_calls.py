"""LLM calls per training run: the chain cache → surrogate → LLM against one LLM call per step.

The LLM is the fake Claude server of ``fakes`` (real Messages API on loopback) answering
after ``--latency`` seconds as the heuristic driver would, except for ``--noise`` of the prompts,
whose answer is replaced by another action. Which prompts are replaced is a function of the
prompt's text (a hash), so the same prompt always gets the same answer, as from a real LLM
asked at temperature 0, and "what the LLM would have said" is defined for every step, asked
or not.

What runs, all against one real oracle (``python -m oracle_service``, chain
``cache,surrogate,claude``) with a shared call budget:

1. **bootstrap**: ``--bootstrap`` observations of mixed heuristic/random driving are labeled by
   the LLM through ``POST /label``; a surrogate (XGBoost on scene features) is fitted on them
   and swapped in with ``PUT /backend`` at ``--min-confidence``;
2. **training**: a real DQN (``trainer.train``, the thesis's defaults, one env) for
   ``--timesteps`` steps, shaped by the oracle. The surrogate answers what it is sure of; the
   rest goes to the LLM while the budget allows, and once it is spent the surrogate's own guess
   answers (flagged ``fallback``). The budget is paced: every ``--refit-every`` steps the limit
   grows by an equal share of ``--calls`` and ``python -m surrogate.refit`` refits the surrogate
   on the bootstrap plus the distillation log (every LLM answer so far) and swaps it in;
3. **baseline**: the same training with the chain ``claude`` alone (one LLM call per step) for
   ``--baseline-steps`` steps; its wall time for the whole run is extrapolated from its rate.

Reported: LLM calls (the fake's own count) per ``--timesteps`` steps against the baseline's one
per step, who answered the steps, the agreement with what the LLM would have answered on every
step it was not asked (and with the noise-free heuristic), and the wall time of both.

    .venv/bin/python -m benchmarks.llm_calls [--timesteps 100000] [--calls 1000] [--json out.json]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchmarks._util import free_port, save_result, wait_ready
from fakes import FakeAnthropic
from oracle_service.heuristic import decide
from oracle_service.prompts import build_prompt
from oracle_service.scene import analyse
from oracle_service.schemas import Action, Observation
from trainer.client import OracleClient
from trainer.oracle_process import spawn

ROOT = Path(__file__).resolve().parent.parent
MODEL = "claude-sonnet-5-5"
ADMIN_KEY = "bench-admin"
ACTIONS = [a.name for a in Action]


class NoisyTeacher:
    """The fake LLM's mind: the heuristic's action for a prompt, replaced by another action for
    a ``noise`` share of prompts (chosen by a hash of the prompt's text).

    The fake server sees only the prompt's text, so every observation is registered first
    (:meth:`register`, by whoever sends it to the oracle): the teacher keeps the answer under a
    digest of the user part of its prompt, exactly what the ``claude`` link sends.
    """

    def __init__(self, noise: float, seed: int = 0) -> None:
        if not 0.0 <= noise <= 1.0:
            raise ValueError(f"--noise must be in [0, 1], got {noise}")
        self.noise = noise
        self.seed = seed
        self._answers: dict[bytes, int] = {}
        self._lock = threading.Lock()
        self.unknown = 0  # prompts the fake was asked but nobody registered (must stay 0)

    def register(self, body: dict[str, Any]) -> tuple[int, int]:
        """``(heuristic action, LLM action)`` of one oracle request body."""
        scene = analyse(Observation.model_validate(body))
        clean = int(decide(scene).action)
        user = build_prompt(scene, body.get("prompt", "full")).user
        digest = hashlib.sha256(f"{self.seed}\n{user}".encode()).digest()
        draw = int.from_bytes(digest[:8], "big")
        answer = clean
        if (draw % 1_000_000) < self.noise * 1_000_000:
            answer = (clean + 1 + (draw // 1_000_000) % (len(ACTIONS) - 1)) % len(ACTIONS)
        with self._lock:
            self._answers[hashlib.sha256(user.encode()).digest()] = answer
        return clean, answer

    def __call__(self, system: str, user: str) -> str:
        with self._lock:
            answer = self._answers.get(hashlib.sha256(user.encode()).digest())
            if answer is None:
                self.unknown += 1
        if answer is None:
            return "I do not recognise this scene."  # unparsable: the link fails, and it shows
        reason = "Weighing the gaps and speeds around the ego vehicle."
        return f"{reason}\nFinal decision: {ACTIONS[answer]}"


@dataclass
class Tally:
    """Every shaped step: who answered, and whether that matches the LLM and the heuristic."""

    sources: Counter[str] = field(default_factory=Counter)
    steps: int = 0
    not_asked: int = 0
    agree_llm: int = 0
    agree_heuristic: int = 0
    confident: int = 0  # surrogate answers above the threshold
    confident_agree_llm: int = 0
    llm_answers_matching: int = 0  # sanity: an LLM answer equals the teacher's
    llm_answers: int = 0
    misses: int = 0
    windows: list[dict[str, Any]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, rec: dict[str, Any], clean: int, llm: int) -> None:
        source = rec["source"]
        if source == "surrogate" and rec["fallback"]:
            source += " (guess)"
        with self.lock:
            self.steps += 1
            self.sources[source] += 1
            if rec["source"] == "claude":
                self.llm_answers += 1
                self.llm_answers_matching += rec["action"] == llm
                return
            self.not_asked += 1
            self.agree_llm += rec["action"] == llm
            self.agree_heuristic += rec["action"] == clean
            if source == "surrogate":
                self.confident += 1
                self.confident_agree_llm += rec["action"] == llm


class RecordingClient(OracleClient):
    """An :class:`OracleClient` that registers every body with the teacher before sending it
    and tallies every answer (the trainer's wrapper uses it unchanged)."""

    def __init__(self, *args: Any, teacher: NoisyTeacher, tally: Tally, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.teacher = teacher
        self.tally = tally

    def recommend_batch(self, observations: list[dict[str, Any]]) -> list[dict[str, Any]]:
        truth = [self.teacher.register(body) for body in observations]
        try:
            recs = super().recommend_batch(observations)
        except Exception:
            with self.tally.lock:
                self.tally.misses += len(observations)
            raise
        for rec, (clean, llm) in zip(recs, truth, strict=True):
            self.tally.add(rec, clean, llm)
        return recs


def bootstrap_rows(n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` dataset rows (unlabeled) of mixed heuristic/random driving in the training's
    traffic, spread over episodes."""
    import numpy as np

    from surrogate.dataset import DatasetConfig, simulate_chunk

    config = DatasetConfig(
        samples=n, seed=seed, policy="mixed", epsilon=0.5, vehicles_density=(1.0, 1.0),
        initial_spacing=(1.0, 1.0), ego_spacing=(2.0, 2.0), initial_lane=(0, 3), duration=40,
    )  # fmt: skip
    rows: list[dict[str, Any]] = []
    chunk = 0
    while len(rows) < 3 * n:
        rows += simulate_chunk(config, chunk)
        chunk += 1
    rng = np.random.default_rng(seed)
    picked = sorted(rng.choice(len(rows), n, replace=False).tolist())
    return [rows[i] for i in picked]


def label(client: OracleClient, bodies: list[dict[str, Any]]) -> list[dict[str, Any]]:
    job = client.label(bodies, backend="claude")
    while True:
        status = client.label_status(job["job_id"])
        if status["state"] != "running":
            break
        print(f"  bootstrap labels: {status['done']}/{status['total']}", file=sys.stderr)
        time.sleep(5.0)
    if status["state"] != "done":
        raise RuntimeError(f"bootstrap labeling ended {status['state']}: {status}")
    return client.label_results(job["job_id"])


def refit(data: Path, cache_dir: Path, out: Path, url: str, threshold: float, log: Path) -> float:
    """``python -m surrogate.refit`` → a new model swapped in; returns its wall time."""
    start = time.perf_counter()
    with log.open("a") as f:
        subprocess.run(
            [sys.executable, "-m", "surrogate.refit", "--data", str(data), "--distill",
             str(cache_dir), "--out", str(out), "--oracle-url", url, "--admin-key", ADMIN_KEY,
             "--min-confidence", str(threshold)],
            check=True, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT,
        )  # fmt: skip
    return time.perf_counter() - start


def train(
    url: str, out: Path, timesteps: int, seed: int, client: OracleClient, learning_starts: int
) -> float:
    from trainer.train import TrainConfig
    from trainer.train import train as run

    config = TrainConfig(
        shaping="oracle", timesteps=timesteps, seed=seed, out=out, oracle_url=url,
        oracle_timeout=30.0, learning_starts=learning_starts, progress_bar=False,
        checkpoint_every=10**9,
    )  # fmt: skip
    start = time.perf_counter()
    run(config, client=client)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--calls", type=int, default=1000, help="the LLM call budget of the run")
    parser.add_argument("--bootstrap", type=int, default=400, help="of the budget, labeled first")
    parser.add_argument("--refit-every", type=int, default=10_000, help="[steps]")
    parser.add_argument("--min-confidence", type=float, default=0.8)
    parser.add_argument("--latency", type=float, default=1.5, help="[s] of the fake LLM")
    parser.add_argument("--noise", type=float, default=0.10, help="share of answers replaced")
    parser.add_argument("--baseline-steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workdir", type=Path, default=None, help="default: a new temp dir")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--plot", type=Path, default=None, help="who answered, per window (PNG)")
    parser.add_argument("--replot", type=Path, default=None, help="only plot this result file")
    args = parser.parse_args(argv)
    if args.replot is not None:
        target = args.plot or args.replot.with_suffix(".png")
        out = plot(json.loads(args.replot.read_text()), target)
        print(f"plot: {out}")
        return 0
    if not 0 < args.bootstrap < args.calls:
        parser.error("--bootstrap must be positive and below --calls")
    if args.timesteps < args.refit_every:
        parser.error("--timesteps must be at least --refit-every")

    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-calls-"))
    work.mkdir(parents=True, exist_ok=True)
    cache_dir = work / "cache"
    teacher = NoisyTeacher(args.noise, seed=args.seed)
    fake = FakeAnthropic(answer=teacher, latency=args.latency, seed=args.seed)
    result: dict[str, Any] = {"args": {k: str(v) for k, v in vars(args).items()}}
    with fake:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        server = spawn(
            port, cache_dir, (work / "oracle.log").open("wb"), "cache,surrogate,claude",
            ORACLE_ADMIN_KEY=ADMIN_KEY, ANTHROPIC_API_KEY="sk-bench", ANTHROPIC_BASE_URL=fake.url,
            ORACLE_CLAUDE_MODEL=MODEL, ORACLE_LLM_CONCURRENCY="8",
            ORACLE_BUDGET_CALLS=str(args.bootstrap),
        )  # fmt: skip
        try:
            wait_ready(url)
            result.update(run(args, work, url, cache_dir, teacher, fake))
        finally:
            server.terminate()
            server.wait(timeout=30)
    result["unregistered_prompts"] = teacher.unknown
    report(result)
    save_result("llm_calls", result, args.json)
    if "windows" in result:
        print(f"plot: {plot(result, args.plot or work / 'llm_calls.png')}")
    print(f"work files (oracle log, models, runs): {work}")
    return 0


def run(
    args: argparse.Namespace,
    work: Path,
    url: str,
    cache_dir: Path,
    teacher: NoisyTeacher,
    fake: FakeAnthropic,
) -> dict[str, Any]:
    import pandas as pd

    from surrogate.dataset import COLUMNS

    admin = OracleClient(url, admin_key=ADMIN_KEY, timeout=60.0)
    start = time.perf_counter()
    print(f"bootstrap: {args.bootstrap} observations labeled by the LLM ...", file=sys.stderr)
    rows = bootstrap_rows(args.bootstrap, args.seed)
    bodies = [json.loads(r["observation"]) for r in rows]
    for body in bodies:
        teacher.register(body)
    labels = label(admin, bodies)
    for row, lab in zip(rows, sorted(labels, key=lambda r: r["index"]), strict=True):
        row.update(action=lab["action"], label=lab["label"], source=lab["source"], backend="claude")
    data = work / "bootstrap.parquet"
    pd.DataFrame(rows, columns=list(COLUMNS)).to_parquet(data, index=False)
    log = work / "refit.log"
    # The first fit: the bootstrap alone (the distillation log holds the same answers).
    refit_seconds = [refit(data, cache_dir, work / "model-0.joblib", url, args.min_confidence, log)]
    bootstrap_calls = fake.calls
    bootstrap_seconds = time.perf_counter() - start
    print(f"bootstrap: {bootstrap_calls} LLM calls, {bootstrap_seconds:.0f} s", file=sys.stderr)

    windows = args.timesteps // args.refit_every
    per_window = (args.calls - args.bootstrap) / windows
    tally = Tally()
    client = RecordingClient(url, teacher=teacher, tally=tally, timeout=30.0)
    stop = threading.Event()

    def pacer() -> None:
        """Every ``--refit-every`` steps: a window's share of the budget and a refit."""
        done = 0
        last: dict[str, Any] = {"steps": 0, "calls": fake.calls, **dict(tally.sources)}
        admin.set_budget(limit_calls=round(args.bootstrap + per_window))
        while not stop.is_set() and done < windows - 1:
            time.sleep(0.5)
            if tally.steps < (done + 1) * args.refit_every:
                continue
            done += 1
            now = {"steps": tally.steps, "calls": fake.calls, **dict(tally.sources)}
            tally.windows.append(_window(last, now))
            last = now
            admin.set_budget(limit_calls=round(args.bootstrap + per_window * (done + 1)))
            model = work / f"model-{done}.joblib"
            refit_seconds.append(refit(data, cache_dir, model, url, args.min_confidence, log))
            print(
                f"  {tally.steps} steps, {fake.calls} LLM calls, refit {done} in "
                f"{refit_seconds[-1]:.0f} s; {dict(tally.sources)}",
                file=sys.stderr,
            )
        stop.wait()
        tally.windows.append(_window(last, {"steps": tally.steps, "calls": fake.calls,
                                            **dict(tally.sources)}))  # fmt: skip

    thread = threading.Thread(target=pacer, daemon=True)
    thread.start()
    print(f"training {args.timesteps} steps on cache,surrogate,claude ...", file=sys.stderr)
    wall = train(url, work / "run-chain", args.timesteps, args.seed, client, 200)
    stop.set()
    thread.join(timeout=120)
    chain_calls = fake.calls
    budget = admin.budget()

    print(f"baseline: {args.baseline_steps} steps with one LLM call per step ...", file=sys.stderr)
    admin.set_backend(["claude"])
    admin.set_budget(limit_calls=None)
    base_tally = Tally()
    base_client = RecordingClient(url, teacher=teacher, tally=base_tally, timeout=30.0)
    before = fake.calls
    # Learning from step 32, so that nearly every measured step pays for its gradient step too.
    base_wall = train(url, work / "run-baseline", args.baseline_steps, args.seed, base_client, 32)
    base_calls = fake.calls - before
    base_rate = args.baseline_steps / base_wall
    return {
        "bootstrap_calls": bootstrap_calls,
        "bootstrap_seconds": bootstrap_seconds,
        "llm_calls": chain_calls,
        "llm_calls_in_training": chain_calls - bootstrap_calls,
        "budget": budget,
        "steps": tally.steps,
        "misses": tally.misses,
        "sources": dict(tally.sources),
        "not_asked": tally.not_asked,
        "agreement_llm": tally.agree_llm / max(tally.not_asked, 1),
        "agreement_heuristic": tally.agree_heuristic / max(tally.not_asked, 1),
        "agreement_llm_confident": tally.confident_agree_llm / max(tally.confident, 1),
        "llm_answers_matching_teacher": tally.llm_answers_matching / max(tally.llm_answers, 1),
        "windows": tally.windows,
        "refit_seconds": refit_seconds,
        "wall_seconds": wall,
        "baseline_steps": base_tally.steps,
        "baseline_calls": base_calls,
        "baseline_sources": dict(base_tally.sources),
        "baseline_rate": base_rate,
        "baseline_wall_extrapolated": args.timesteps / base_rate,
        "timesteps": args.timesteps,
        "noise_ceiling": 1.0 - args.noise,
    }


def _window(last: dict[str, Any], now: dict[str, Any]) -> dict[str, Any]:
    steps = now["steps"] - last["steps"]
    return {
        "steps": f"{last['steps']}..{now['steps']}",
        "llm_calls": now["calls"] - last["calls"],
        **{
            k: (now.get(k, 0) - last.get(k, 0)) / max(steps, 1)
            for k in ("cache", "surrogate", "surrogate (guess)", "claude")
        },
    }


def plot(r: dict[str, Any], path: Path) -> Path:
    """Who answered, window by window, and the LLM calls each window made."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    windows = r["windows"]
    labels = [w["steps"] for w in windows]
    kinds = [("cache", "tab:gray"), ("surrogate", "tab:green"),
             ("surrogate (guess)", "tab:olive"), ("claude", "tab:red")]  # fmt: skip
    fig, (ax, calls) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True,
                                    gridspec_kw={"height_ratios": [3, 1]})  # fmt: skip
    bottom = [0.0] * len(windows)
    for kind, colour in kinds:
        share = [100 * w.get(kind, 0.0) for w in windows]
        ax.bar(labels, share, bottom=bottom, color=colour, label=kind)
        bottom = [b + v for b, v in zip(bottom, share, strict=True)]
    ax.set_ylabel("share of the window's steps [%]")
    ax.set_ylim(0, 100)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(
        f"cache → surrogate → LLM: {r['llm_calls']} LLM calls for {r['steps']:,} steps; "
        f"agreement with the LLM {r['agreement_llm']:.3f}",
        fontsize=9,
    )
    calls.bar(labels, [w["llm_calls"] for w in windows], color="tab:red")
    calls.set_ylabel("LLM calls")
    calls.set_xlabel("training steps")
    plt.setp(calls.get_xticklabels(), rotation=30, ha="right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def report(r: dict[str, Any]) -> None:
    if "steps" not in r:
        return
    n = r["timesteps"]
    print(f"\n{r['steps']} training steps (of {n}); LLM: fake Claude, {r['args']['latency']} s, "
          f"{float(r['args']['noise']):.0%} of prompts answered otherwise")  # fmt: skip
    print(f"  LLM calls, cache → surrogate → LLM : {r['llm_calls']} ({r['bootstrap_calls']} "
          f"bootstrap labels + {r['llm_calls_in_training']} in training)")  # fmt: skip
    print(f"  LLM calls, one per step            : {n} (measured {r['baseline_calls']} "
          f"over {r['baseline_steps']} steps)")  # fmt: skip
    print(f"  figure: calls per {n} steps         : {r['llm_calls']} "
          f"({r['llm_calls'] / n:.2%} of the baseline's; target <= 1000)")  # fmt: skip
    share = {k: v / max(r["steps"], 1) for k, v in r["sources"].items()}
    print("  answered by: " + ", ".join(f"{k} {v:.1%}" for k, v in sorted(share.items())))
    print(f"  agreement with the LLM on the {r['not_asked']} steps it was not asked: "
          f"{r['agreement_llm']:.3f} (ceiling {r['noise_ceiling']:.2f}: the noise is unlearnable); "
          f"confident surrogate answers alone: {r['agreement_llm_confident']:.3f}")  # fmt: skip
    print(f"  agreement with the noise-free heuristic there: {r['agreement_heuristic']:.3f}")
    print(
        f"  training wall time: {r['wall_seconds']:.0f} s (+ {r['bootstrap_seconds']:.0f} s "
        f"bootstrap) vs {r['baseline_wall_extrapolated']:.0f} s extrapolated for one call "
        f"per step ({r['baseline_rate']:.2f} steps/s over {r['baseline_steps']} steps)"
    )
    print(f"  unregistered prompts at the fake: {r['unregistered_prompts']} (must be 0)")
    for w in r["windows"]:
        print("   ", json.dumps({k: round(v, 3) if isinstance(v, float) else v
                                 for k, v in w.items()}))  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
