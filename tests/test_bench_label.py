"""``benchmarks.label_latency``'s pieces (the benchmark itself runs by hand: ``make bench-label``)
and its row of the summary table."""

from __future__ import annotations

import json
from pathlib import Path

from benchmarks import summary
from benchmarks.label_latency import job_bodies, random_scenes
from oracle_service.contract.schemas import LabelRequest, Observation
from oracle_service.domain.prompts import build_prompt
from oracle_service.domain.scene import analyse


def test_jobs_stay_under_the_body_limit_and_keep_every_item():
    items = random_scenes(3000, seed=0)
    bodies = job_bodies(items, limit=200_000)
    assert len(bodies) > 1 and all(len(b) < 200_000 for b in bodies)
    parsed = [LabelRequest.model_validate_json(b) for b in bodies]
    assert sum(len(p.items) for p in parsed) == 3000 and {p.backend for p in parsed} == {
        "heuristic"
    }
    prompts = {
        build_prompt(analyse(Observation.model_validate(o)), "full").user for o in items[:300]
    }
    assert len(prompts) > 290  # nearly all distinct: the jobs do not come from the cache


def test_summary_row_judges_both_targets(tmp_path: Path) -> None:
    res = tmp_path / "results"
    res.mkdir()
    report = {
        "items": 100_000, "idle": {"p99_ms": 3.0}, "labeling": {"p99_ms": 12.0},
        "p99_ratio": 4.0, "errors": 0, "rate_ratio": 0.8,
        "loaded_items_per_s": 2400, "standalone_items_per_s": 3000,
        "_meta": {"date": "2026-12-15 22:00 UTC", "machine": "m", "command": "c"},
    }  # fmt: skip
    (res / "label_latency.json").write_text(json.dumps(report))
    found, _ = summary.rows(res)
    mine = [r for r in found if r.source == "label_latency"]
    assert [r.met for r in mine] == [False, True]  # 4x idle is over 3x; 80% of standalone
    assert "12.0 ms" in mine[0].measured and "3.0 ms" in mine[0].baseline
