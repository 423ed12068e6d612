"""``surrogate.dataset`` end to end: real highway-env, a real oracle over HTTP, resumable."""

from __future__ import annotations

import json
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import ClassVar

import pandas as pd
import pytest

from surrogate import labeling
from surrogate.dataset import COLUMNS, DatasetConfig, Parts, build, main, simulate_chunk
from surrogate.errors import DatasetMismatch, LabelingFailed, SurrogateError
from trainer.client import OracleClient

pytestmark = pytest.mark.integration
SMALL = {"duration": 6, "chunk_episodes": 2}


class CountingClient(OracleClient):
    labels = 0

    def label(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        self.labels += 1
        return super().label(*args, **kwargs)


def test_labels_through_the_oracle_and_resumes(oracle_server, tmp_path: Path) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    out = tmp_path / "labels.parquet"
    config = DatasetConfig(samples=10, **SMALL)
    with CountingClient(server.url, timeout=30) as client:
        first = build(config, out, client, quiet=True)
    assert list(first.columns) == list(COLUMNS) and len(first) == 10
    assert set(first["source"]) == {"heuristic"} and set(first["backend"]) == {"heuristic"}
    assert first["vehicles_density"].between(0.5, 2.5).all()
    body = json.loads(first["observation"][0])
    assert body["env"] == "highway" and len(body["kinematics"]) == 15
    part0 = Parts(out, config).path(0)
    stamp = part0.stat().st_mtime_ns

    # More samples: the saved chunk is reused as it is, new chunks are simulated and labeled.
    more = DatasetConfig(samples=30, **SMALL)
    with CountingClient(server.url, timeout=30) as client:
        second = build(more, out, client, quiet=True)
    assert part0.stat().st_mtime_ns == stamp
    assert len(second) == 30
    pd.testing.assert_frame_equal(second.iloc[:10], first)
    assert pd.read_parquet(out).shape[0] == 30

    # Other settings on the same output: refused with a clear message, nothing touched.
    with pytest.raises(DatasetMismatch, match="other settings"):
        Parts(out, DatasetConfig(samples=30, epsilon=0.5, **SMALL))


def test_a_job_submitted_before_a_crash_is_polled_not_resent(oracle_server, tmp_path) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    out = tmp_path / "labels.parquet"
    config = DatasetConfig(samples=5, **SMALL)
    parts = Parts(out, config)
    rows = simulate_chunk(config, 0)
    with OracleClient(server.url, timeout=30) as client:
        job = client.label([json.loads(r["observation"]) for r in rows], backend="heuristic")
    parts.set_jobs(0, [job["job_id"]])  # ... and the process died before the part was saved
    with CountingClient(server.url, timeout=30) as client:
        data = build(config, out, client, quiet=True)
        assert client.labels == 0  # chunk 0 came from the job already submitted
    assert len(data) == 5


class RecordingPool(ThreadPoolExecutor):
    """The pool ``build`` uses, in threads, recording which chunks it was asked to simulate."""

    chunks: ClassVar[list[int]] = []

    def submit(self, fn, /, *args, **kwargs):  # type: ignore[no-untyped-def, override]
        RecordingPool.chunks.append(args[1])
        return super().submit(fn, *args, **kwargs)


def test_no_chunk_is_simulated_beyond_what_the_samples_need(
    oracle_server, tmp_path, monkeypatch
) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    monkeypatch.setattr(labeling, "ProcessPoolExecutor", RecordingPool)
    RecordingPool.chunks = []
    with OracleClient(server.url, timeout=30) as client:
        # A chunk holds at most 2 x 6 rows: 5 samples need one chunk, even with 3 workers.
        build(DatasetConfig(samples=5, **SMALL), tmp_path / "a.parquet", client, True, True, 3)
        assert RecordingPool.chunks == [0]
        # 40 need at least 4; the pool keeps workers + 1 chunks ahead while more are needed.
        RecordingPool.chunks = []
        data = build(DatasetConfig(samples=40, **SMALL), tmp_path / "b.parquet", client,
                     True, True, 2)  # fmt: skip
    assert len(data) == 40
    assert RecordingPool.chunks[:3] == [0, 1, 2]  # the first ahead, before any was labeled
    parts = sorted(p.name for p in (tmp_path / "b.parquet.parts").glob("part-*"))
    # The chunks that were simulated and not needed: at most the workers' lookahead.
    assert len(RecordingPool.chunks) - len(parts) <= 2


def test_simulation_is_deterministic() -> None:
    config = DatasetConfig(samples=5, **SMALL)
    a, b = simulate_chunk(config, 1), simulate_chunk(config, 1)
    assert a == b and a[0]["episode"] == 2


def test_simulation_raises_no_environment_checker_warning() -> None:
    # gymnasium's passive checker warned at every chunk that two steps return one object.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rows = simulate_chunk(DatasetConfig(samples=2, duration=2, chunk_episodes=1), 0)
    assert len(rows) == 2
    shared = [str(w.message) for w in caught if "share an object" in str(w.message)]
    assert not shared, shared


def test_bad_arguments_are_named(capsys) -> None:
    assert main(["--epsilon", "2", "--out", "/tmp/x.parquet"]) == 2
    assert "--epsilon must be in [0, 1]" in capsys.readouterr().err
    assert main(["--density", "0,1", "--out", "/tmp/x.parquet"]) == 2
    assert "vehicles_density must be > 0" in capsys.readouterr().err


def test_another_settings_run_is_refused_by_main(oracle_server, tmp_path, capsys) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    out = tmp_path / "labels.parquet"
    Parts(out, DatasetConfig(samples=5, **SMALL))
    argv = ["--oracle-url", server.url, "--out", str(out), "--samples", "5", "--duration", "6",
            "--chunk-episodes", "2", "--epsilon", "0.5", "--quiet"]  # fmt: skip
    assert main(argv) == 2
    assert "holds a dataset made with other settings" in capsys.readouterr().err


def test_a_failed_job_is_the_surrogates_error(oracle_server, tmp_path) -> None:
    """A job the oracle ends ``failed`` raises LabelingFailed, not the trainer's client error."""
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    out = tmp_path / "labels.parquet"
    config = DatasetConfig(samples=5, **SMALL)

    class FailingJobs(OracleClient):
        def label_status(self, job_id: str):  # type: ignore[no-untyped-def]
            return {**super().label_status(job_id), "state": "failed", "error": "disk full"}

    with FailingJobs(server.url, timeout=30) as client, pytest.raises(LabelingFailed) as failed:
        build(config, out, client, quiet=True)
    assert "failed: disk full" in str(failed.value)
    assert isinstance(failed.value, SurrogateError)
