"""The surrogate in a running oracle over real HTTP: load at start, hot swap, refusal, refit."""

from __future__ import annotations

import json
import shutil
import threading
from pathlib import Path

import httpx
import pandas as pd
import pytest

from oracle_service.contract.schemas import Observation
from oracle_service.domain.heuristic.safety import unsafe_actions
from oracle_service.domain.scene import analyse
from surrogate import refit
from tests.distill_lines import log_line

pytestmark = pytest.mark.integration
ADMIN = {"X-Admin-Key": "admin-secret"}


def batch(frame: pd.DataFrame, n: int = 64) -> list[dict]:
    return [json.loads(o) for o in frame["observation"][:n]]


def test_loaded_at_start_and_answering_batches(
    oracle_server, model_file: Path, labeled_frame
) -> None:
    server = oracle_server(
        ORACLE_CHAIN="cache,surrogate,heuristic",
        ORACLE_SURROGATE_PATH=str(model_file),
        ORACLE_SURROGATE_MIN_CONFIDENCE="0.0",
    )
    state = httpx.get(server.url + "/backend", timeout=30).json()
    assert state["links"]["surrogate"]["available"] is True
    assert state["surrogate_path"] == str(model_file)
    bodies = batch(labeled_frame)
    items = httpx.post(server.url + "/recommend/batch", json={"items": bodies}, timeout=30).json()
    assert {i["source"] for i in items["items"]} == {"surrogate"}
    # The surrogate's answers name the unsafe actions of the service's own scene analysis.
    unsafe = [unsafe_actions(analyse(Observation(**b))) for b in bodies]
    assert [i["unsafe"] for i in items["items"]] == unsafe
    metrics = httpx.get(server.url + "/metrics", timeout=30).text
    assert 'oracle_answers_total{fallback="false",source="surrogate"} 64.0' in metrics


def test_hot_swap_under_traffic_and_refusal(
    oracle_server, model_file: Path, labeled_frame, tmp_path: Path
) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic", ORACLE_ADMIN_KEY="admin-secret")
    body = {"items": batch(labeled_frame, 32)}
    errors: list[str] = []
    stop = threading.Event()

    def traffic() -> None:
        with httpx.Client(base_url=server.url, timeout=30) as client:
            while not stop.is_set():
                r = client.post("/recommend/batch", json=body)
                if r.status_code != 200:
                    errors.append(f"{r.status_code} {r.text}")

    worker = threading.Thread(target=traffic)
    worker.start()
    try:
        # Without the admin key nothing is loaded.
        put = {"chain": ["surrogate", "heuristic"], "surrogate_min_confidence": 0.0,
               "surrogate_path": str(model_file)}  # fmt: skip
        assert httpx.put(server.url + "/backend", json=put, timeout=30).status_code == 401
        swapped = httpx.put(server.url + "/backend", json=put, headers=ADMIN, timeout=30)
        assert swapped.status_code == 200, swapped.text
        assert swapped.json()["links"]["surrogate"]["available"] is True
        first_id = swapped.json()["links"]["surrogate"]["detail"].split(" ")[0]
        # A refused file: 422 naming why, and the chain and model stay as they were.
        bad = tmp_path / "bad.skops"
        bad.write_bytes(b"garbage")
        refused = httpx.put(
            server.url + "/backend",
            json={"chain": ["heuristic"], "surrogate_path": str(bad)},
            headers=ADMIN,
            timeout=30,
        )
        assert refused.status_code == 422
        assert "could not be loaded as a surrogate model" in refused.json()["detail"]
        state = httpx.get(server.url + "/backend", timeout=30).json()
        assert state["chain"] == ["surrogate", "heuristic"]
        assert state["surrogate_path"] == str(model_file)
        assert state["links"]["surrogate"]["detail"].startswith(first_id)
        assert "last load refused" in state["links"]["surrogate"]["detail"]
        # A second model file (a copy) swaps in while requests keep flowing.
        copy = tmp_path / "second.skops"
        shutil.copy(model_file, copy)
        again = httpx.put(server.url + "/backend", json={**put, "surrogate_path": str(copy)},
                          headers=ADMIN, timeout=30)  # fmt: skip
        assert again.status_code == 200 and again.json()["surrogate_path"] == str(copy)
        answers = httpx.post(server.url + "/recommend/batch", json=body, timeout=30).json()
        assert {i["source"] for i in answers["items"]} == {"surrogate"}
    finally:
        stop.set()
        worker.join()
    assert errors == []  # no request failed during the swaps


def test_refit_from_the_distillation_log_swaps_in(
    oracle_server, labeled_parquet: Path, labeled_frame, tmp_path: Path, capsys
) -> None:
    # The log as the oracle writes it: one JSON object per LLM answer. Here the "LLM" says
    # SLOWER for the first 200 observations, which the refit must learn over the dataset's
    # labels of the same observations.
    log = tmp_path / "cache" / "distill" / "llm-answers.jsonl"
    log.parent.mkdir(parents=True)
    with log.open("w") as f:
        for body in batch(labeled_frame, 200):
            f.write(json.dumps(log_line(body, 4, "claude:test", ts=0.0)) + "\n")
        f.write('{"torn": ')  # a crash mid-line: skipped
    server = oracle_server(ORACLE_CHAIN="cache,heuristic", ORACLE_ADMIN_KEY="admin-secret")
    out = tmp_path / "models" / "refit.skops"
    code = refit.main(
        [
            "--data",
            str(labeled_parquet),
            "--distill",
            str(tmp_path / "cache"),
            "--model",
            "rf",
            "--out",
            str(out),
            "--oracle-url",
            server.url,
            "--admin-key",
            "admin-secret",
            "--min-confidence",
            "0.0",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "200 LLM answers" in printed and "swapped into" in printed
    merged = pd.read_parquet(out.with_name("refit.data.parquet"))
    assert len(merged) == len(labeled_frame)  # the 200 replaced their dataset rows
    assert (merged["backend"] == "distill").sum() == 200
    state = httpx.get(server.url + "/backend", timeout=30).json()
    assert state["surrogate_path"] == str(out.resolve()) and state["chain"] == [
        "cache",
        "heuristic",
    ]
    assert state["surrogate_min_confidence"] == 0.0
    # The swapped-in model learned the LLM's word on the observations it answered.
    httpx.put(server.url + "/backend", json={"chain": ["surrogate", "heuristic"],
              "surrogate_min_confidence": 0.0}, headers=ADMIN, timeout=30)  # fmt: skip
    answers = httpx.post(server.url + "/recommend/batch", json={"items": batch(labeled_frame, 200)},
                         timeout=30)  # fmt: skip
    labels = [i["label"] for i in answers.json()["items"]]
    before = int((labeled_frame["label"][:200] == "SLOWER").sum())
    # A fifth of the log's answers are held out of the fit; most of the rest must be learned.
    assert labels.count("SLOWER") > max(100, 3 * before)


def test_refit_needs_a_log(tmp_path: Path, capsys) -> None:
    assert refit.main(["--distill", str(tmp_path), "--out", str(tmp_path / "m.skops")]) == 2
    assert "no distillation log" in capsys.readouterr().err
    log = tmp_path / "llm-answers.jsonl"
    log.write_text(json.dumps({"observation": {"env": "roundabout"}, "action": 1}) + "\n")
    assert refit.main(["--distill", str(log), "--out", str(tmp_path / "m.skops")]) == 2
    assert "nothing to fit: the dataset and the log hold no highway rows" in capsys.readouterr().err
    missing = ["--distill", str(log), "--data", str(tmp_path / "none.parquet"), "--out", "m.skops"]
    assert refit.main(missing) == 2
    assert "no dataset at" in capsys.readouterr().err
