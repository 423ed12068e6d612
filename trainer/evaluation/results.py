"""What an evaluation measures: one :class:`EpisodeResult` per episode and run, and one
:class:`PolicySummary` per policy (the metric definitions are in ``trainer.evaluate``)."""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field


@dataclass
class EpisodeResult:
    """One episode of one policy (one of its runs)."""

    policy: str  # "rl" | "llm" | "rl+llm" (or any key of evaluate's ``policies``)
    member: str  # which model of the policy: run directory name, or "oracle"
    seed: int
    decisions: int
    driving_s: float  # [s] of simulated time
    env_return: float  # sum of highway-env's reward
    crashed: bool  # the ego collided at some step
    mean_speed: float  # [m/s] ego speed after each decision, averaged
    lane_changes: int
    speed_flips: int  # consecutive FASTER->SLOWER or SLOWER->FASTER decisions
    agreed: int  # decisions equal to the oracle's recommendation
    actions: list[int] = field(default_factory=list, repr=False)  # the actions executed
    shield_interventions: int = 0  # decisions whose action the shield replaced (--shield)
    video: str | None = None  # path of the MP4 of this episode, if filmed

    @property
    def success(self) -> bool:
        return not self.crashed

    @property
    def agreement(self) -> float:
        return self.agreed / self.decisions if self.decisions else math.nan

    @property
    def lane_changes_per_min(self) -> float:
        return _per_minute(self.lane_changes, self.driving_s)

    @property
    def flips_per_min(self) -> float:
        return _per_minute(self.speed_flips, self.driving_s)


def _per_minute(count: int, seconds: float) -> float:
    return count / (seconds / 60.0) if seconds > 0 else math.nan


@dataclass
class PolicySummary:
    """A policy's metrics over all its runs and episodes."""

    policy: str
    runs: int
    episodes: int  # episodes x runs
    decisions: int
    mean_return: float
    std_return: float  # over episodes (all runs)
    success_rate: float  # [0, 1]
    collision_rate: float  # [0, 1] = 1 - success_rate
    mean_speed: float  # [m/s] over all decisions
    lane_changes_per_min: float  # total lane changes / total minutes driven
    flips_per_min: float  # total FASTER<->SLOWER flips / total minutes driven
    agreement: float  # [0, 1] over all decisions
    shield_interventions: float = 0.0  # per episode (mean): actions the shield replaced


METRICS: dict[str, str] = {  # PolicySummary field -> label with units (table and plots)
    "mean_return": "mean env return",
    "success_rate": "success rate",
    "collision_rate": "collision rate",
    "mean_speed": "mean speed [m/s]",
    "lane_changes_per_min": "lane changes [1/min]",
    "flips_per_min": "FASTER<->SLOWER flips [1/min]",
    "agreement": "agreement with oracle",
}
EPISODE_METRIC = {  # the per-episode value whose spread gives a summary metric's error bar
    "mean_return": "env_return",
    "mean_speed": "mean_speed",
    "lane_changes_per_min": "lane_changes_per_min",
    "flips_per_min": "flips_per_min",
    "agreement": "agreement",
}


def summarize(results: Sequence[EpisodeResult]) -> list[PolicySummary]:
    """One :class:`PolicySummary` per policy, in the order the policies first appear."""
    by_policy: dict[str, list[EpisodeResult]] = {}
    for r in results:
        by_policy.setdefault(r.policy, []).append(r)
    summaries = []
    for policy, rs in by_policy.items():
        decisions = sum(r.decisions for r in rs)
        seconds = sum(r.driving_s for r in rs)
        returns = [r.env_return for r in rs]
        success = sum(r.success for r in rs) / len(rs)
        summaries.append(
            PolicySummary(
                policy=policy,
                runs=len({r.member for r in rs}),
                episodes=len(rs),
                decisions=decisions,
                mean_return=statistics.fmean(returns),
                std_return=statistics.pstdev(returns),
                success_rate=success,
                collision_rate=1.0 - success,
                mean_speed=sum(r.mean_speed * r.decisions for r in rs) / max(decisions, 1),
                lane_changes_per_min=_per_minute(sum(r.lane_changes for r in rs), seconds),
                flips_per_min=_per_minute(sum(r.speed_flips for r in rs), seconds),
                agreement=sum(r.agreed for r in rs) / max(decisions, 1),
                shield_interventions=statistics.fmean(r.shield_interventions for r in rs),
            )
        )
    return summaries
