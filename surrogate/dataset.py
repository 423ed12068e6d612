"""``python -m surrogate.dataset``: simulate highway traffic, label it through the oracle, save it.

The thesis's recipe: every episode draws the four knobs (vehicles density, initial spacing,
initial lane, ego spacing) at random; every observation of the episode is sent to the oracle for
the action a careful driver would take; the observations, the env settings, the episode and the
label are saved. Here the labeling goes through the oracle's persisted ``/label`` jobs, so an
LLM backend is paid once per distinct prompt and a crash of either side loses nothing.

How the ego moves while the data is collected is ``--policy``: ``mixed`` (default) follows the
heuristic driver but takes a random action with probability ``--epsilon``, so that the data holds
both the states a careful driver reaches and the odd ones a learning agent visits.

Resuming. The work is cut into chunks of ``--chunk-episodes`` episodes. Each chunk is simulated
(deterministically from ``--seed``), sent as ``/label`` jobs whose ids are written to
``<out>.parts/state.json`` before anything waits on them, and saved as its own Parquet part once
labeled. A rerun with the same arguments skips the parts already saved and polls the jobs
already submitted (the oracle itself resumes a job after a restart), so nothing is simulated
or labeled twice. The final file is the parts concatenated, cut to ``--samples`` rows.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from oracle_service.heuristic import decide
from oracle_service.scene import analyse
from oracle_service.schemas import Action, Observation
from surrogate.errors import DatasetMismatch, LabelingFailed, SurrogateError
from trainer.client import OracleClient, OracleError
from trainer.envs import EnvConfig, make_env
from trainer.observation import OracleObserver

log = logging.getLogger("surrogate.dataset")

JOB_ITEMS = 1000  # observations per /label job (about 1.3 MB of JSON, under the body limit)
POLICIES = ("mixed", "heuristic", "random")
COLUMNS = (
    "episode", "step", "env_seed", "vehicles_density", "initial_spacing", "ego_spacing",
    "initial_lane", "observation", "policy_action", "action", "label", "source", "backend",
)  # fmt: skip


@dataclass(frozen=True)
class DatasetConfig:
    """What determines the data: a rerun continues only with the same values."""

    samples: int = 20_000
    seed: int = 0
    backend: str | None = "heuristic"  # None: the oracle's current chain
    policy: str = "mixed"
    epsilon: float = 0.3  # probability of a random action under the mixed policy
    vehicles_density: tuple[float, float] = (0.5, 2.5)
    initial_spacing: tuple[float, float] = (0.5, 2.0)
    ego_spacing: tuple[float, float] = (1.0, 3.0)
    initial_lane: tuple[int, int] = (0, 3)
    lanes_count: int = 4
    duration: int = 40  # [s] per episode (one decision per second)
    chunk_episodes: int = 25

    def __post_init__(self) -> None:
        if self.samples < 1:
            raise ValueError(f"--samples must be >= 1, got {self.samples}")
        if self.policy not in POLICIES:
            raise ValueError(f"--policy must be one of {POLICIES}, got {self.policy!r}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"--epsilon must be in [0, 1], got {self.epsilon}")
        if self.chunk_episodes < 1:
            raise ValueError(f"--chunk-episodes must be >= 1, got {self.chunk_episodes}")
        # EnvConfig validates the knob ranges and the lanes.
        self.env_config()

    def env_config(self) -> EnvConfig:
        return EnvConfig(
            env="highway",
            fast=True,
            vehicles_density=self.vehicles_density,
            initial_spacing=self.initial_spacing,
            ego_spacing=self.ego_spacing,
            initial_lane=self.initial_lane,
            lanes_count=self.lanes_count,
            duration=self.duration,
        )

    def fingerprint(self) -> str:
        """Of everything but ``samples`` (asking for more continues the same sequence)."""
        data = {k: v for k, v in asdict(self).items() if k != "samples"}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def simulate_chunk(config: DatasetConfig, chunk: int) -> list[dict[str, Any]]:
    """The rows (without labels) of the episodes of ``chunk``; a pure function of its inputs."""
    env = make_env(config.env_config())
    observer = OracleObserver(env)
    _skip_agent_observation(env)
    rows: list[dict[str, Any]] = []
    try:
        for episode in range(chunk * config.chunk_episodes, (chunk + 1) * config.chunk_episodes):
            env_seed = config.seed * 1_000_003 + episode
            rng = np.random.default_rng(env_seed)
            _, info = env.reset(seed=env_seed)
            knobs = info["knobs"]
            last: int | None = None
            for step in range(config.duration):
                body = observer.observe(last)
                action = _policy_action(config, body, rng)
                rows.append(
                    {
                        "episode": episode,
                        "step": step,
                        "env_seed": env_seed,
                        "vehicles_density": float(knobs["vehicles_density"]),
                        "initial_spacing": float(knobs["initial_spacing"]),
                        "ego_spacing": float(knobs["ego_spacing"]),
                        "initial_lane": int(knobs["initial_lane_id"]),
                        "observation": json.dumps(body, separators=(",", ":")),
                        "policy_action": action,
                    }
                )
                _, _, terminated, truncated, _ = env.step(action)
                last = action
                if terminated or truncated:
                    break
    finally:
        env.close()
    return rows


def _skip_agent_observation(env: Any) -> None:
    """Nothing here reads the agent's normalized observation, which highway-env builds through
    pandas at every step (a third of the simulation time): return zeros of its shape instead."""
    observation_type = env.unwrapped.observation_type
    zeros = np.zeros(observation_type.space().shape, dtype=np.float32)
    observation_type.observe = lambda: zeros


def _policy_action(config: DatasetConfig, body: dict[str, Any], rng: np.random.Generator) -> int:
    explore = config.policy == "random" or (
        config.policy == "mixed" and rng.random() < config.epsilon
    )
    if explore:
        return int(rng.integers(len(Action)))
    return int(decide(analyse(Observation.model_validate(body))).action)


class Parts:
    """``<out>.parts/``: one Parquet file per labeled chunk and ``state.json`` with the jobs."""

    def __init__(self, out: Path, config: DatasetConfig, fresh: bool = False) -> None:
        self.dir = out.with_name(out.name + ".parts")
        self.state_path = self.dir / "state.json"
        self.dir.mkdir(parents=True, exist_ok=True)
        fingerprint = config.fingerprint()
        if fresh:
            for path in self.dir.glob("part-*.parquet"):
                path.unlink()
            self.state_path.unlink(missing_ok=True)
        if self.state_path.exists():
            self.state = json.loads(self.state_path.read_text())
            if self.state.get("fingerprint") != fingerprint:
                raise DatasetMismatch(
                    f"{self.dir} holds a dataset made with other settings "
                    f"({self.state.get('config')}); rerun with the same arguments to continue, "
                    "or pass --fresh to start over, or choose another --out"
                )
        else:
            self.state = {"fingerprint": fingerprint, "config": asdict(config), "jobs": {}}
            self._save_state()

    def path(self, chunk: int) -> Path:
        return self.dir / f"part-{chunk:05d}.parquet"

    def done(self, chunk: int) -> bool:
        return self.path(chunk).exists()

    def rows(self, chunk: int) -> int:
        meta = self.state.get("rows", {}).get(str(chunk))
        if meta is not None:
            return int(meta)
        return len(pd.read_parquet(self.path(chunk), columns=["step"]))

    def jobs(self, chunk: int) -> list[str] | None:
        return self.state["jobs"].get(str(chunk))

    def set_jobs(self, chunk: int, job_ids: list[str]) -> None:
        self.state["jobs"][str(chunk)] = job_ids
        self._save_state()

    def save(self, chunk: int, frame: pd.DataFrame) -> None:
        tmp = self.path(chunk).with_suffix(".tmp")
        frame.to_parquet(tmp, index=False)
        os.replace(tmp, self.path(chunk))  # a crash leaves no half-written part
        self.state.setdefault("rows", {})[str(chunk)] = len(frame)
        self.state["jobs"].pop(str(chunk), None)
        self._save_state()

    def _save_state(self) -> None:
        tmp = self.state_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.state, indent=1))
        os.replace(tmp, self.state_path)


def label_chunk(
    client: OracleClient,
    parts: Parts,
    chunk: int,
    rows: list[dict[str, Any]],
    backend: str | None,
    poll: float = 0.2,
) -> pd.DataFrame:
    """Label the rows of a chunk through ``/label`` jobs (reusing those already submitted)."""
    items = [json.loads(r["observation"]) for r in rows]
    job_ids = parts.jobs(chunk)
    if job_ids is not None and not _jobs_known(client, job_ids):
        log.warning("the oracle does not know the jobs of chunk %d any more; resubmitting", chunk)
        job_ids = None
    if job_ids is None:
        job_ids = [
            client.label(items[i : i + JOB_ITEMS], backend=backend)["job_id"]
            for i in range(0, len(items), JOB_ITEMS)
        ]
        parts.set_jobs(chunk, job_ids)
    labels: list[dict[str, Any]] = []
    for job_id in job_ids:
        while True:
            status = client.label_status(job_id)
            if status["state"] != "running":
                break
            time.sleep(poll)
        if status["state"] == "failed":
            raise LabelingFailed(f"label job {job_id} failed: {status.get('error')}")
        results = sorted(client.label_results(job_id), key=lambda r: r["index"])
        labels.extend(results)
    if len(labels) != len(rows):
        raise LabelingFailed(
            f"chunk {chunk}: {len(rows) - len(labels)} of {len(rows)} observations came back "
            "unlabeled (see the oracle's log); rerun to retry them"
        )
    frame = pd.DataFrame(rows)
    frame["action"] = [int(r["action"]) for r in labels]
    frame["label"] = [r["label"] for r in labels]
    frame["source"] = [r["source"] for r in labels]
    frame["backend"] = backend or "chain"
    return frame[list(COLUMNS)]


def _jobs_known(client: OracleClient, job_ids: list[str]) -> bool:
    for job_id in job_ids:
        try:
            client.label_status(job_id)
        except OracleError:
            return False
    return True


def build(
    config: DatasetConfig,
    out: Path,
    client: OracleClient,
    fresh: bool = False,
    quiet: bool = False,
    workers: int = 1,
) -> pd.DataFrame:
    """Simulate and label until ``config.samples`` rows exist, then write ``out``.

    ``workers`` processes simulate the next chunks while the current one is being labeled."""
    parts = Parts(out, config, fresh=fresh)
    have = 0
    bar = tqdm(total=config.samples, desc="labeled", unit="obs", disable=quiet, file=sys.stderr)
    chunks = _chunks()
    pending: deque[tuple[int, Future[list[dict[str, Any]]] | None]] = deque()
    used: list[int] = []
    with ProcessPoolExecutor(max_workers=max(workers, 1)) as pool:

        def queue_next() -> None:
            chunk = next(chunks)
            pending.append(
                (chunk, None if parts.done(chunk) else pool.submit(_simulate, config, chunk))
            )

        try:
            for _ in range(max(workers, 1) + 1):
                queue_next()
            while have < config.samples:
                chunk, future = pending.popleft()
                queue_next()
                if future is None:
                    rows_done = parts.rows(chunk)
                else:
                    frame = label_chunk(client, parts, chunk, future.result(), config.backend)
                    parts.save(chunk, frame)
                    rows_done = len(frame)
                used.append(chunk)
                have += rows_done
                bar.update(min(rows_done, config.samples - bar.n))
        finally:
            for _, future in pending:
                if future is not None:
                    future.cancel()
            bar.close()
    data = pd.concat([pd.read_parquet(parts.path(k)) for k in used], ignore_index=True)
    data = data.iloc[: config.samples]
    tmp = out.with_suffix(out.suffix + ".tmp")
    data.to_parquet(tmp, index=False)
    os.replace(tmp, out)
    (out.with_name(out.name + ".json")).write_text(
        json.dumps({"config": asdict(config), "rows": len(data)}, indent=1)
    )
    return data


def _simulate(config: DatasetConfig, chunk: int) -> list[dict[str, Any]]:
    import torch

    torch.set_num_threads(1)
    return simulate_chunk(config, chunk)


def _chunks() -> Iterator[int]:
    chunk = 0
    while True:
        yield chunk
        chunk += 1


def _pair(kind: type) -> Any:
    def parse(text: str) -> tuple[Any, Any]:
        values = [kind(v) for v in text.replace(",", " ").split()]
        if len(values) == 1:
            values *= 2
        if len(values) != 2:
            raise argparse.ArgumentTypeError(f"expected LOW,HIGH or one value, got {text!r}")
        return values[0], values[1]

    return parse


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    d = DatasetConfig()
    p = argparse.ArgumentParser(
        prog="python -m surrogate.dataset",
        description="Simulate highway episodes with the thesis's knobs drawn at random, label "
        "every observation through the oracle's /label jobs, save Parquet (resumable).",
    )
    p.add_argument("--out", type=Path, default=Path("data/labels.parquet"))
    p.add_argument("--samples", type=int, default=d.samples)
    p.add_argument(
        "--backend",
        default=d.backend,
        help="link to label with: heuristic, claude, openai, surrogate, or 'chain' for the "
        "oracle's current answer chain (default: heuristic)",
    )
    p.add_argument(
        "--oracle-url",
        default=None,
        help="a running oracle; default: start a local one with the heuristic driver",
    )
    p.add_argument("--api-key", default=os.environ.get("ORACLE_API_KEY"))
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--policy", choices=POLICIES, default=d.policy)
    p.add_argument("--epsilon", type=float, default=d.epsilon)
    p.add_argument("--density", type=_pair(float), default=d.vehicles_density, metavar="LOW,HIGH")
    p.add_argument(
        "--initial-spacing", type=_pair(float), default=d.initial_spacing, metavar="LOW,HIGH"
    )
    p.add_argument("--ego-spacing", type=_pair(float), default=d.ego_spacing, metavar="LOW,HIGH")
    p.add_argument("--initial-lane", type=_pair(int), default=d.initial_lane, metavar="LOW,HIGH")
    p.add_argument("--lanes", type=int, default=d.lanes_count)
    p.add_argument("--duration", type=int, default=d.duration, help="[s] per episode")
    p.add_argument("--chunk-episodes", type=int, default=d.chunk_episodes)
    p.add_argument("--cache-dir", type=Path, default=None, help="of the local oracle")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="simulation processes")
    p.add_argument("--fresh", action="store_true", help="discard the parts of an earlier run")
    p.add_argument("--quiet", action="store_true")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)
    try:
        config = DatasetConfig(
            samples=args.samples,
            seed=args.seed,
            backend=None if args.backend == "chain" else args.backend,
            policy=args.policy,
            epsilon=args.epsilon,
            vehicles_density=args.density,
            initial_spacing=args.initial_spacing,
            ego_spacing=args.ego_spacing,
            initial_lane=args.initial_lane,
            lanes_count=args.lanes,
            duration=args.duration,
            chunk_episodes=args.chunk_episodes,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    from trainer.oracle_process import local_oracle

    try:
        if args.oracle_url:
            with OracleClient(args.oracle_url, api_key=args.api_key, timeout=30.0) as client:
                data = build(config, args.out, client, args.fresh, args.quiet, args.workers)
        else:
            cache_dir = args.cache_dir or args.out.with_name(args.out.name + ".oracle")
            with local_oracle(cache_dir) as url, OracleClient(url, timeout=30.0) as client:
                data = build(config, args.out, client, args.fresh, args.quiet, args.workers)
    except DatasetMismatch as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (OracleError, SurrogateError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    counts = data["label"].value_counts().to_dict()
    print(
        f"{len(data)} labeled observations from {data['episode'].nunique()} episodes in "
        f"{time.perf_counter() - start:.0f} s -> {args.out}\nlabels: {counts}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
