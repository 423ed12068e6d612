"""Labeling simulated chunks through the oracle's ``/label`` jobs, resumably.

The work is cut into chunks of ``chunk_episodes`` episodes. Each chunk is simulated
(:mod:`surrogate.simulation`), sent as ``/label`` jobs whose ids are written to
``<out>.parts/state.json`` before anything waits on them, and saved as its own Parquet part once
labeled (:class:`Parts`). A rerun with the same settings skips the parts already saved and polls
the jobs already submitted (the oracle itself resumes a job after a restart), so nothing is
simulated or labeled twice. The final file is the parts concatenated, cut to ``samples`` rows.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm import tqdm

from common.files import replacing, write_atomically
from surrogate.errors import DatasetMismatch, LabelingFailed
from surrogate.simulation import DatasetConfig, simulate_in_worker
from trainer.client import OracleClient
from trainer.errors import OracleRequestFailed

log = logging.getLogger("surrogate.dataset")

JOB_ITEMS = 1000  # observations per /label job (about 1.3 MB of JSON, under the body limit)
COLUMNS = (
    "episode", "step", "env_seed", "vehicles_density", "initial_spacing", "ego_spacing",
    "initial_lane", "observation", "policy_action", "action", "label", "source", "backend",
)  # fmt: skip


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
        with replacing(self.path(chunk)) as tmp:  # a crash leaves no half-written part
            frame.to_parquet(tmp, index=False)
        self.state.setdefault("rows", {})[str(chunk)] = len(frame)
        self.state["jobs"].pop(str(chunk), None)
        self._save_state()

    def _save_state(self) -> None:
        write_atomically(self.state_path, json.dumps(self.state, indent=1))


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
        except OracleRequestFailed:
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

    ``workers`` processes simulate the next chunks while the current one is being labeled,
    but no more chunks are started than the rows still missing need (by the rows per chunk
    seen so far; at first, a chunk's most): a pool cannot stop a chunk it has started, so a
    speculative chunk would be simulated, and waited for, in vain."""
    parts = Parts(out, config, fresh=fresh)
    have = 0
    bar = tqdm(total=config.samples, desc="labeled", unit="obs", disable=quiet, file=sys.stderr)
    chunks = _chunks()
    pending: deque[tuple[int, Future[list[dict[str, Any]]] | None]] = deque()
    used: list[int] = []
    seen: list[int] = []  # rows of the chunks done so far

    def expected() -> float:  # the rows the pending chunks will give (saved ones: known)
        per_chunk = sum(seen) / len(seen) if seen else config.chunk_episodes * config.duration
        return sum(per_chunk if future is not None else parts.rows(k) for k, future in pending)

    with ProcessPoolExecutor(max_workers=max(workers, 1)) as pool:

        def queue_next() -> None:
            chunk = next(chunks)
            pending.append(
                (
                    chunk,
                    None if parts.done(chunk) else pool.submit(simulate_in_worker, config, chunk),
                )
            )

        def top_up() -> None:
            while not pending or (
                len(pending) <= max(workers, 1) and have + expected() < config.samples
            ):
                queue_next()

        try:
            top_up()
            while have < config.samples:
                chunk, future = pending.popleft()
                if future is None:
                    rows_done = parts.rows(chunk)
                else:
                    frame = label_chunk(client, parts, chunk, future.result(), config.backend)
                    parts.save(chunk, frame)
                    rows_done = len(frame)
                used.append(chunk)
                seen.append(rows_done)
                have += rows_done
                bar.update(min(rows_done, config.samples - bar.n))
                if have < config.samples:
                    top_up()
        finally:
            for _, future in pending:
                if future is not None:
                    future.cancel()
            bar.close()
    data = pd.concat([pd.read_parquet(parts.path(k)) for k in used], ignore_index=True)
    data = data.iloc[: config.samples]
    with replacing(out) as tmp:
        data.to_parquet(tmp, index=False)
    (out.with_name(out.name + ".json")).write_text(
        json.dumps({"config": asdict(config), "rows": len(data)}, indent=1)
    )
    return data


def _chunks() -> Iterator[int]:
    chunk = 0
    while True:
        yield chunk
        chunk += 1
