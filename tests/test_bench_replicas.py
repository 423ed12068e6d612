"""benchmarks.replicas: its arithmetic and report, its ledger part on the oracle's own ledgers
against a real Redis of the test's own, and one run of the whole benchmark at tiny sizes (each
part must give figures; their values are noise here and are not checked)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

import benchmarks._util
from benchmarks import replicas
from oracle_service.store.connection import connect, key
from tests.conftest import distinct_observations
from tests.helpers.servers import RedisServer, need_binary


def test_ratios_are_per_round_and_the_headline_names_every_part() -> None:
    results = {"redis": [80.0, 90.0, 45.0], "files": [100.0, 100.0, 50.0]}
    assert replicas.ratios(results, "redis", "files") == [0.8, 0.9, 0.9]
    with pytest.raises(ValueError):  # rounds missing on one side are an error, not a zip
        replicas.ratios({"a": [1.0], "b": [1.0, 2.0]}, "a", "b")
    report = {
        "store": {"ratio_redis_vs_files": 0.85, "ratio_by_round": [0.8, 0.9]},
        "balancer": {"ratio_nginx3_vs_direct1": 1.7, "ratio_nginx1_vs_direct1": 0.9},
        "ledger": {
            "sqlite": {"overhead_ms": 0.5, "share_of_llm_call": 0.0003},
            "redis": {"overhead_ms": 1.5, "share_of_llm_call": 0.001},
        },
    }
    words = replicas.headline(report)
    assert "from Redis: 0.85 x the disk cache" in words and "target >= 0.60" in words
    assert "1.70 x one direct" in words and "one behind nginx: 0.90 x" in words
    assert "bookkeeping sqlite: 0.500 ms" in words and "bookkeeping redis: 1.500 ms" in words
    assert replicas.headline({"ledger": report["ledger"]}).count(";") == 1  # only what ran


def test_ledger_part_times_the_app_link_on_each_ledger_and_leaves_nothing_held(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    args = argparse.Namespace(rounds=2, calls=5)
    report = replicas.ledger_part(tmp_path, redis_server.url, distinct_observations(1)[0], args)
    assert set(report) == {"calls_per_round", "llm_call_s", "bare", "sqlite", "redis"}
    for arm in replicas.LEDGER_ARMS:
        assert 0 < report[arm]["median_ms"] <= report[arm]["p99_ms"]
    for arm in ("sqlite", "redis"):
        assert report[arm]["calls_counted"] == 10  # every call reserved and settled
        assert {"overhead_ms", "share_of_llm_call"} <= set(report[arm])
    # The cross-replica lock was taken and given back: results kept, no lock left.
    client = connect(redis_server.url, decode_responses=True)
    try:
        flights = list(client.scan_iter(match=key("flight", "*")))
        assert len(flights) == 10 and all(k.endswith(":result") for k in flights)
        assert client.hlen(key("budget", "reservations")) == 0
    finally:
        client.close()


@pytest.mark.slow  # the benchmark's Redis, nginx and oracles
@pytest.mark.integration
def test_the_benchmark_runs_every_part_at_tiny_sizes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    for tool in ("wrk", "redis-server"):
        need_binary(tool, "/usr/bin", "/usr/sbin")
    need_binary("nginx", "/usr/sbin", "/usr/local/sbin")
    monkeypatch.setattr(benchmarks._util, "RESULTS", tmp_path / "results")  # not the repo's
    out = tmp_path / "replicas.json"
    argv = ["--duration", "1", "--rounds", "1", "--connections", "2", "--bodies", "2"]
    assert replicas.main([*argv, "--calls", "3", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert (tmp_path / "results" / "replicas.json").is_file()
    store = report["store"]
    assert store["redis_answers_after_warm_up"] >= 2  # the warm-up went into Redis
    assert set(store["req_per_s_by_round"]) == {"files", "redis"}
    assert all(len(v) == 1 and v[0] > 0 for v in store["req_per_s_by_round"].values())
    assert len(store["ratio_by_round"]) == 1 and store["ratio_redis_vs_files"] > 0
    balancer = report["balancer"]
    assert set(balancer["req_per_s_by_round"]) == {"direct-1", "nginx-1", "nginx-3"}
    assert all(len(v) == 1 and v[0] > 0 for v in balancer["req_per_s_by_round"].values())
    assert balancer["ratio_nginx3_vs_direct1"] > 0 and balancer["ratio_nginx1_vs_direct1"] > 0
    ledger = report["ledger"]
    assert all(ledger[arm]["calls_counted"] == 3 for arm in ("sqlite", "redis"))
    assert ledger["bare"]["median_ms"] > 0
    assert report["_meta"]["benchmark"] == "replicas"
    printed = capsys.readouterr().out
    assert "/recommend from Redis:" in printed and "bookkeeping redis:" in printed
