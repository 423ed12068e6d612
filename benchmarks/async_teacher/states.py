"""The benchmark's bootstrap recipe: states of mixed heuristic/random driving in the training's
traffic (``highway-fast-v0``, 4 lanes, density 1), spread over episodes.

bench-calls's bootstrap labels them by the teacher (through the study's bootstrap,
:func:`trainer.study.async_run.bootstrap`), its free-labels baseline by the heuristic
(:mod:`benchmarks.async_teacher.free_labels`), and the prompt teacher's tests decide on 400 of
them (``benchmarks.prompt_teacher.states``). The recipe came from the first LLM benchmark
(``benchmarks/llm_calls/``, retired), so its states are those of the published figures."""

from __future__ import annotations

from typing import Any


def bootstrap_rows(n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` dataset rows (unlabeled: ``surrogate.dataset``'s columns up to ``policy_action``)
    of mixed heuristic/random driving in the training's traffic, picked at random (``seed``)
    among three times as many, so that they spread over episodes."""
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
