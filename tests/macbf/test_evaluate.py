"""Evaluation: episodes, the table and figures, and the shipped checkpoint's safety."""

from __future__ import annotations

import csv
from pathlib import Path

import torch

from macbf import comparison, evaluate
from macbf.config import EvalConfig

SHIPPED = Path(__file__).resolve().parents[2] / EvalConfig.checkpoint


def test_lqr_episode_reaches_goals() -> None:
    cfg = EvalConfig()
    s, g = evaluate.scenario("random", 8, cfg, seed=0)
    ep = evaluate.run_episode("lqr", s, g, cfg, 50)
    assert ep.goal_reach == 1.0 and ep.dist_error < 0.05
    assert 0.0 <= ep.safe_sum / ep.steps <= 1.0


def test_structured_lqr_collides_in_the_centre() -> None:
    # all agents head straight for the centre at the same time: LQR cannot stay safe
    cfg = EvalConfig()
    s, g = evaluate.scenario("circle", 16, cfg, seed=0)
    ep = evaluate.run_episode("lqr", s, g, cfg, 80, keep=True)
    assert ep.unsafe is not None and ep.unsafe.any()
    assert ep.trajectory is not None and ep.trajectory.shape == (ep.steps + 1, 16, 4)


def test_episodes_shrink_with_n() -> None:
    cfg = EvalConfig(episodes=5, agent_budget=2048)
    assert [evaluate.episodes_for(n, cfg) for n in (8, 512, 1024, 4096)] == [5, 4, 2, 1]


def test_evaluate_writes_table_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    evaluate.main(
        [
            "--checkpoint", str(SHIPPED), "--agent-counts", "8", "--scenarios", "random", "circle",
            "--episodes", "1", "--eval-steps", "4", "--structured-steps", "4", "--refine-steps",
            "3", "--gif-agents", "8", "--out-dir", str(out), "--no-progress", "--num-threads", "1",
        ]
    )  # fmt: skip
    with open(out / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["scenario"], r["policy"]) for r in rows] == [
        (k, p) for k in ("random", "circle") for p in ("lqr", "macbf", "macbf+refine")
    ]
    assert all(0.0 <= float(r["safety_ratio"]) <= 1.0 for r in rows)
    assert (out / "results.md").read_text().count("\n") == 2 + len(rows)
    for name in ("safety_vs_n.png", "trajectories_random_8.png", "circle_8_macbf+refine.gif"):
        assert (out / name).stat().st_size > 1000
    with open(out / "policy_vs_lqr.csv") as fh:
        compared = list(csv.DictReader(fh))
    assert [c["scenario"] for c in compared] == ["random", "circle"]
    by = {(r["scenario"], r["policy"]): float(r["safety_ratio"]) for r in rows}
    for c in compared:
        assert float(c["safety_lqr"]) == by[(c["scenario"], "lqr")]
        assert float(c["safety_policy"]) == by[(c["scenario"], "macbf")]
        assert c["policy_safer"] == str(by[(c["scenario"], "macbf")] > by[(c["scenario"], "lqr")])
        assert c["episodes_policy_safer"] in ("0/1", "1/1")
    assert (out / "policy_vs_lqr.md").read_text().startswith("The learned policy alone is ")


def _row(
    kind: str, n: int, policy: str, safety: float, episodes: tuple[float, ...], reach: float = 1.0
) -> dict:
    return {"scenario": kind, "N": n, "policy": policy, "episodes": len(episodes),
            "safety_ratio": safety, "goal_reach": reach, "episode_safety": episodes}  # fmt: skip


def test_policy_vs_lqr_per_n_and_its_verdict() -> None:
    rows = [
        _row("random", 8, "lqr", 0.95, (0.96, 0.94)),
        _row("random", 8, "macbf", 0.96, (0.97, 0.93)),  # pooled safer, 1 of 2 episodes
        _row("random", 8, "macbf+refine", 0.99, (0.99, 0.99)),
        _row("random", 32, "lqr", 0.95, (0.95,)),
        _row("random", 32, "macbf", 0.95, (0.95,)),  # level is not safer
        _row("circle", 32, "macbf", 0.99, (0.99,)),  # no lqr row: not compared
    ]
    table = comparison.policy_vs_lqr(rows)
    assert [(c["scenario"], c["N"], c["policy_safer"]) for c in table] == [
        ("random", 8, True),
        ("random", 32, False),
    ]
    assert table[0]["episodes_policy_safer"] == "1/2" and table[1]["safety_refine"] is None
    assert abs(table[0]["policy_minus_lqr"] - 0.01) < 1e-12
    text = comparison.verdict(table)
    assert "safer than LQR in 1 of 2" in text and "random N = 8 (0.9600 vs 0.9500" in text
    never = comparison.verdict(table[1:])
    assert never.startswith("The learned policy alone is never safer than LQR (random; N = 32)")
    assert "nothing to compare" in comparison.verdict([])
    assert table[0]["policy_safer_at_reach"] and "1 of them at LQR's goal reach" in text


def test_safety_bought_with_goals_is_named_in_the_verdict() -> None:
    rows = [
        _row("swap", 64, "lqr", 0.90, (0.90,), reach=1.0),
        _row("swap", 64, "macbf", 0.99, (0.99,), reach=0.44),  # safer, but stands still
    ]
    table = comparison.policy_vs_lqr(rows)
    assert table[0]["policy_safer"] and not table[0]["policy_safer_at_reach"]
    text = comparison.verdict(table)
    assert "0 of them at LQR's goal reach" in text and "goal reach 0.440 vs 1.000" in text


def test_shipped_checkpoint_is_small_and_loads() -> None:
    assert SHIPPED.stat().st_size < 2_000_000
    ckpt = torch.load(SHIPPED, weights_only=False)
    assert ckpt["config"]["num_agents"] <= 32  # trained with at most 32 agents
    evaluate.load_networks(SHIPPED, EvalConfig())


def test_shipped_checkpoint_is_safe_at_32_agents() -> None:
    """Fixed seeds: pooled safety >= 0.99 with refinement, above LQR's, reach >= 90% of LQR's."""
    torch.set_num_threads(1)
    cfg = EvalConfig()
    cbf, policy = evaluate.load_networks(SHIPPED, cfg)
    safe = {"lqr": 0.0, "macbf+refine": 0.0}
    steps = dict.fromkeys(safe, 0)
    reach = dict.fromkeys(safe, 0.0)
    for seed in range(3):
        s, g = evaluate.scenario("random", 32, cfg, seed=cfg.seed + seed)
        for controller in safe:
            ep = evaluate.run_episode(controller, s, g, cfg, cfg.eval_steps, cbf, policy)
            safe[controller] += ep.safe_sum
            steps[controller] += ep.steps
            reach[controller] += ep.goal_reach / 3
    ratio = {c: safe[c] / steps[c] for c in safe}
    assert ratio["macbf+refine"] >= 0.99
    assert ratio["macbf+refine"] > ratio["lqr"]
    assert reach["macbf+refine"] >= 0.9 * reach["lqr"]
