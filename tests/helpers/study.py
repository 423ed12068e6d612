"""A study's evaluations without running one: the folder a finished evaluation leaves
(``episodes.csv`` written by the evaluator's own writer, and ``results.csv``), for the tests of
what the study reads back (the choice, the confirmation, the report)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from trainer.evaluation.report import write_episodes_csv
from trainer.evaluation.results import EpisodeResult

__all__ = ["episode", "write_evaluation"]

DECISIONS = 10
DRIVING_S = 120.0  # [s]: 2 lane changes are 1.0 a minute, 1 speed flip 0.5


def episode(
    policy: str,
    seed: int,
    *,
    env_return: float,
    crashed: bool,
    mean_speed: float = 22.0,
    shield_interventions: int = 0,
) -> EpisodeResult:
    """One episode of ``policy``: ten decisions, half of them the oracle's, always ``IDLE``."""
    return EpisodeResult(
        policy=policy,
        member="m",
        seed=seed,
        decisions=DECISIONS,
        driving_s=DRIVING_S,
        env_return=env_return,
        crashed=crashed,
        mean_speed=mean_speed,
        lane_changes=2,
        speed_flips=1,
        agreed=DECISIONS // 2,
        actions=[1] * DECISIONS,
        shield_interventions=shield_interventions,
    )


def write_evaluation(folder: Path, episodes: Sequence[EpisodeResult]) -> None:
    """``folder`` as a finished evaluation of ``episodes`` leaves it."""
    folder.mkdir(parents=True)
    write_episodes_csv(episodes, folder / "episodes.csv")
    (folder / "results.csv").write_text("policy\np\n")
