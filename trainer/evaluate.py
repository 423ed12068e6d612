"""Evaluate ``rl``, ``llm`` and ``rl+llm`` driving policies on the same seeded episodes.

* ``rl``: a DQN trained on the env reward (``RUN/config.json`` ``"shaping": "none"``);
* ``llm``: the oracle itself: at every decision it is asked with the wire contract's
  observation (:class:`trainer.observation.OracleObserver`) and its action is taken;
* ``rl+llm``: a DQN trained with the oracle-shaped reward (``"shaping": "oracle"``).

Episode ``k`` is ``env.reset(seed=seed0 + k)`` for every policy and every run. The oracle is
asked for every state any policy visits (``/recommend/batch``, one call per decision of up to
``batch`` episodes driven side by side); its answer is the ``llm`` policy's action and the
reference of the agreement of the others. Metrics per policy (over all its runs and episodes):

* mean env return: highway-env's own reward summed over the episode (never the shaped one);
* success rate: share of episodes without a collision of the ego at any step (other vehicles
  running into it included); collision rate = 1 - success rate;
* mean speed [m/s]: the ego's speed after every decision, averaged over all decisions;
* lane changes per minute: the ego's lane index changing between two consecutive decisions
  while it stays on the same road segment, per minute of simulated driving (these three are
  the definitions of ``benchmarks/heuristic_driver.py``);
* agreement: share of decisions whose action equals the oracle's recommendation for that state
  (asked with the policy's own previous action as ``last_action``; 1.0 for ``llm`` by design);
* FASTER<->SLOWER flips per minute: two consecutive decisions that are FASTER then SLOWER or
  SLOWER then FASTER (a smoothness figure; lower is smoother).

The environment is the ``EnvConfig`` the runs were trained with (``RUN/config.json`` ``"env"``),
with ``--env-config`` overrides; ``--slow`` switches the highway to ``highway-v0`` (15 Hz
simulation) instead of ``highway-fast-v0``. Outputs in ``--out``: ``results.csv`` (one row per
policy), ``episodes.csv`` (one row per episode and run), ``results.md``, PNG learning curves and
metric bars (:mod:`trainer.plots`) and MP4 videos of the first ``--videos`` episodes of every
policy (its first run; :mod:`trainer.video`).

    python -m trainer.evaluate --env highway --rl runs/rl-s0 runs/rl-s1 \\
        --rl-llm runs/shaped-s0 runs/shaped-s1 --oracle-url http://127.0.0.1:8000 \\
        --episodes 20 --seed0 1000 --videos 1 --out runs/eval-highway
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import re
import statistics
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from oracle_service.cli import add_arguments, from_args, option
from oracle_service.schemas import ACTION_NAMES, ENV_NAMES, MAX_BATCH, EnvName, PromptVariant
from trainer.client import OracleClient
from trainer.envs import EnvConfig, make_env
from trainer.errors import OracleRequestFailed, OracleUnavailable, RunError
from trainer.observation import OracleObserver
from trainer.video import EpisodeRecorder, VideoConfig

log = logging.getLogger(__name__)

POLICY_NAMES = ("rl", "llm", "rl+llm")
SHAPING_OF = {"rl": "none", "rl+llm": "oracle"}  # RUN/config.json "shaping" each policy needs
FASTER, SLOWER = ACTION_NAMES.index("FASTER"), ACTION_NAMES.index("SLOWER")


# -- runs and policies ------------------------------------------------------------------------
@dataclass
class Run:
    """A training run directory written by ``python -m trainer.train``."""

    path: Path
    config: dict[str, Any]  # RUN/config.json
    env_config: EnvConfig  # config["env"]

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def shaping(self) -> str | None:
        return self.config.get("shaping")

    @property
    def model_path(self) -> Path:
        return self.path / "model.zip"


def load_run(path: str | Path) -> Run:
    """Read ``RUN/config.json`` and check that ``RUN/model.zip`` exists."""
    path = Path(path)
    if not path.is_dir():
        raise RunError(f"run directory {path} does not exist")
    if not (path / "model.zip").is_file():
        raise RunError(f"run directory {path} has no model.zip (is the training finished?)")
    config_path = path / "config.json"
    if not config_path.is_file():
        raise RunError(f"run directory {path} has no config.json")
    try:
        config = json.loads(config_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise RunError(f"{config_path} is not valid JSON: {exc}") from exc
    if not isinstance(config, dict) or not isinstance(config.get("env"), dict):
        raise RunError(f"{config_path} has no 'env' object (an EnvConfig dict)")
    try:
        env_config = EnvConfig.from_dict(config["env"])
    except (TypeError, ValueError) as exc:
        raise RunError(f"{config_path}: 'env' is not a valid EnvConfig: {exc}") from exc
    return Run(path=path, config=config, env_config=env_config)


class Policy(Protocol):
    """Picks the actions of a batch of states; sees the oracle's recommendation for each."""

    name: str  # which model: a run directory's name, or "oracle"

    def act(
        self, observations: np.ndarray, recommendations: Sequence[Mapping[str, Any]]
    ) -> np.ndarray:
        """Actions (DiscreteMetaAction indices) for ``observations`` (stacked agent obs)."""
        ...


class DQNPolicy:
    """A trained ``stable_baselines3.DQN``, acting greedily."""

    def __init__(self, model: Any, name: str = "dqn") -> None:
        self.model = model
        self.name = name

    @classmethod
    def load(cls, run: Run | str | Path) -> DQNPolicy:
        from stable_baselines3 import DQN

        run = run if isinstance(run, Run) else load_run(run)
        return cls(DQN.load(run.model_path, device="cpu"), name=run.name)

    def check_spaces(self, observation_space: Any, action_space: Any) -> None:
        """Raise if the model was trained on other observation or action spaces."""
        expected, got = self.model.observation_space.shape, observation_space.shape
        if expected != got:
            raise RunError(
                f"model {self.name} expects observations of shape {expected}, the evaluation "
                f"env gives {got}; evaluate on the env config it was trained with"
            )
        if getattr(self.model.action_space, "n", None) != getattr(action_space, "n", None):
            raise RunError(
                f"model {self.name} has {self.model.action_space} actions, the evaluation env "
                f"{action_space}"
            )

    def act(
        self, observations: np.ndarray, recommendations: Sequence[Mapping[str, Any]]
    ) -> np.ndarray:
        actions, _ = self.model.predict(observations, deterministic=True)
        return np.asarray(actions).reshape(-1)


class OraclePolicy:
    """The oracle as the driver: takes the recommended action."""

    name = "oracle"

    def act(
        self, observations: np.ndarray, recommendations: Sequence[Mapping[str, Any]]
    ) -> np.ndarray:
        return np.array([int(r["action"]) for r in recommendations], dtype=np.int64)


# -- results ----------------------------------------------------------------------------------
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
    actions: list[int] = field(default_factory=list, repr=False)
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


METRICS: dict[str, str] = {  # PolicySummary field -> label with units (table and plots)
    "mean_return": "mean env return",
    "success_rate": "success rate",
    "collision_rate": "collision rate",
    "mean_speed": "mean speed [m/s]",
    "lane_changes_per_min": "lane changes [1/min]",
    "flips_per_min": "FASTER<->SLOWER flips [1/min]",
    "agreement": "agreement with oracle",
}
_EPISODE_METRIC = {  # the per-episode value whose spread gives a summary metric's error bar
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
            )
        )
    return summaries


# -- driving ----------------------------------------------------------------------------------
class _Episode:
    """One seeded episode in progress, with its metric accumulators."""

    def __init__(
        self,
        env_config: EnvConfig,
        seed: int,
        prompt: str | None,
        film: str | None,
        video: VideoConfig,
    ) -> None:
        self.seed = seed
        self.prompt = prompt
        self.env = make_env(env_config, render_mode="rgb_array" if film else None)
        self.obs, _ = self.env.reset(seed=seed)
        self.observer = OracleObserver(self.env)
        self.recorder = EpisodeRecorder(self.env, film, video) if film else None
        if self.recorder:
            self.recorder.capture(f"seed {seed}  t=0 s")
        self.done = False
        self.env_return = 0.0
        self.crashed = False
        self.speeds: list[float] = []
        self.lane_changes = 0
        self.flips = 0
        self.agreed = 0
        self.actions: list[int] = []

    def body(self) -> dict[str, Any]:
        last = self.actions[-1] if self.actions else None
        body = self.observer.observe(last)
        if self.prompt:
            body["prompt"] = self.prompt
        return body

    def step(self, action: int, recommended: int) -> None:
        base: Any = self.env.unwrapped  # highway-env's AbstractEnv
        before = base.vehicle.lane_index
        if self.recorder:
            self.recorder.caption = (
                f"seed {self.seed}  t={base.time:.0f} s  {ACTION_NAMES[action]}"
                f" (oracle {ACTION_NAMES[recommended]})"
            )
        self.obs, reward, terminated, truncated, info = self.env.step(action)
        ego = base.vehicle
        after = ego.lane_index
        if before[:2] == after[:2] and before[2] != after[2]:
            self.lane_changes += 1
        if self.actions and {self.actions[-1], action} == {FASTER, SLOWER}:
            self.flips += 1
        self.agreed += action == recommended
        self.actions.append(action)
        self.speeds.append(float(ego.speed))
        self.env_return += float(reward)
        self.crashed = self.crashed or bool(ego.crashed or info.get("crashed", False))
        if self.recorder:
            self.recorder.capture()
        self.done = bool(terminated or truncated)

    def result(self, policy: str, member: str, video_path: Path | None) -> EpisodeResult:
        base: Any = self.env.unwrapped  # highway-env's AbstractEnv
        driving_s = len(self.actions) / float(base.config["policy_frequency"])
        video = None
        if self.recorder and video_path is not None:
            video = str(self.recorder.save(video_path))
        self.env.close()
        return EpisodeResult(
            policy=policy,
            member=member,
            seed=self.seed,
            decisions=len(self.actions),
            driving_s=driving_s,
            env_return=self.env_return,
            crashed=self.crashed,
            mean_speed=statistics.fmean(self.speeds) if self.speeds else math.nan,
            lane_changes=self.lane_changes,
            speed_flips=self.flips,
            agreed=self.agreed,
            actions=self.actions,
            video=video,
        )


def _recommend(client: OracleClient, bodies: list[dict[str, Any]]) -> list[dict[str, Any]]:
    if len(bodies) == 1:
        return [client.recommend(bodies[0])]
    answers: list[dict[str, Any]] = []
    for i in range(0, len(bodies), MAX_BATCH):
        answers += client.recommend_batch(bodies[i : i + MAX_BATCH])
    if len(answers) != len(bodies):
        raise RuntimeError(f"oracle answered {len(answers)} items for a batch of {len(bodies)}")
    return answers


def slug(name: str) -> str:
    """A file-name-safe form of a policy name (``rl+llm`` -> ``rl-llm``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-") or "policy"


def evaluate(
    policies: Mapping[str, Policy | Sequence[Policy]],
    env_config: EnvConfig,
    episodes: int,
    seed0: int,
    client: OracleClient,
    *,
    prompt: str | None = "full",
    videos: int = 0,
    video_dir: Path | None = None,
    video: VideoConfig | None = None,
    batch: int = 16,
) -> list[EpisodeResult]:
    """Drive ``episodes`` seeded episodes (seeds ``seed0..``) with every policy and every run.

    ``policies`` maps a policy name to one :class:`Policy` or several (runs of the policy over
    training seeds, each evaluated on all episodes). ``client`` answers the oracle's
    recommendation of every state. ``prompt`` is the prompt variant asked for (as in
    training; None: the service's default). The first ``videos`` episodes of every policy's
    first run are filmed into ``video_dir/<policy>_seed<seed>.mp4``. Up to ``batch``
    episodes run side by side so that one ``/recommend/batch`` call serves a decision of all.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if not 1 <= batch <= MAX_BATCH:
        raise ValueError(f"batch must be in 1..{MAX_BATCH} episodes, got {batch}")
    if videos < 0:
        raise ValueError(f"videos must be >= 0, got {videos}")
    if videos and video_dir is None:
        raise ValueError(f"videos={videos} needs a video_dir")
    video = video or VideoConfig()
    members_of = {
        name: [members] if not isinstance(members, Sequence) else list(members)
        for name, members in policies.items()
    }
    for name, members in members_of.items():
        if not members:
            raise ValueError(f"policy {name!r} has no model to evaluate")
    probe = make_env(env_config)
    for members in members_of.values():
        for member in members:
            check = getattr(member, "check_spaces", None)
            if check is not None:
                check(probe.observation_space, probe.action_space)
    probe.close()

    results: list[EpisodeResult] = []
    for name, members in members_of.items():
        for m, member in enumerate(members):
            started = time.perf_counter()
            finished = 0
            for start in range(0, episodes, batch):
                chunk = []
                for k in range(start, min(start + batch, episodes)):
                    film = f"{name} ({member.name})" if m == 0 and k < videos else None
                    chunk.append(_Episode(env_config, seed0 + k, prompt, film, video))
                while active := [e for e in chunk if not e.done]:
                    answers = _recommend(client, [e.body() for e in active])
                    actions = member.act(np.stack([e.obs for e in active]), answers)
                    if len(actions) != len(active):
                        raise RuntimeError(
                            f"policy {name} ({member.name}) gave {len(actions)} actions for "
                            f"{len(active)} states"
                        )
                    for episode, action, answer in zip(active, actions, answers, strict=True):
                        a = int(action)
                        if not 0 <= a < len(ACTION_NAMES):
                            raise RuntimeError(
                                f"policy {name} ({member.name}) chose action {action!r}"
                            )
                        episode.step(a, int(answer["action"]))
                        if episode.done:
                            finished += 1
                            log.info(
                                "%s (%s): episode %d/%d (seed %d) return %.2f, %s, %.0f s",
                                name,
                                member.name,
                                finished,
                                episodes,
                                episode.seed,
                                episode.env_return,
                                "COLLISION" if episode.crashed else "no collision",
                                time.perf_counter() - started,
                            )
                for episode in chunk:
                    path = None
                    if episode.recorder is not None and video_dir is not None:
                        path = Path(video_dir) / f"{slug(name)}_seed{episode.seed}.mp4"
                    results.append(episode.result(name, member.name, path))
    return results


# -- the environment of an evaluation ---------------------------------------------------------
def resolve_env_config(
    runs: Sequence[Run],
    env: str | None = None,
    slow: bool = False,
    overrides: Mapping[str, Any] | None = None,
) -> tuple[EnvConfig, str]:
    """The ``EnvConfig`` to evaluate on and a sentence saying where it comes from.

    The runs' training config (all runs must share the env name; other differences are
    logged and the first run's config wins), else highway-env's defaults for ``env``; then
    ``overrides`` (``EnvConfig`` fields); ``slow`` sets ``fast=False`` (``highway-v0``).
    """
    if env is not None and env not in ENV_NAMES:
        raise ValueError(f"env must be one of {', '.join(ENV_NAMES)}, got {env!r}")
    if runs:
        first = runs[0]
        for run in runs:
            if env is not None and run.env_config.env != env:
                raise RunError(
                    f"run {run.path} was trained on {run.env_config.env!r}, not --env {env!r}"
                )
            if run.env_config.env != first.env_config.env:
                raise RunError(
                    f"runs {first.path} and {run.path} were trained on different envs "
                    f"({first.env_config.env!r}, {run.env_config.env!r})"
                )
            if run.env_config != first.env_config:
                diff = [
                    f.name
                    for f in dataclasses.fields(EnvConfig)
                    if getattr(run.env_config, f.name) != getattr(first.env_config, f.name)
                ]
                log.warning(
                    "run %s was trained with other env settings than %s (%s); evaluating all "
                    "on the latter",
                    run.path,
                    first.path,
                    ", ".join(diff),
                )
        data = dataclasses.asdict(first.env_config)
        origin = f"the training EnvConfig of {first.path}"
    else:
        data = dataclasses.asdict(EnvConfig(env=env or "highway"))
        origin = "EnvConfig defaults (no runs given)"
    if overrides:
        unknown = set(overrides) - {f.name for f in dataclasses.fields(EnvConfig)}
        if unknown:
            raise ValueError(f"unknown EnvConfig field(s) in the overrides: {sorted(unknown)}")
        data.update(overrides)
        origin += f", overridden with {json.dumps(dict(overrides))}"
    if slow:
        data["fast"] = False
        origin += ", slow (fast=False)"
    return EnvConfig.from_dict(data), origin


def connect(
    url: str, api_key: str | None = None, timeout: float = 10.0, ready_timeout: float = 5.0
) -> OracleClient:
    """An :class:`OracleClient` for ``url`` whose ``/ready`` answered, or OracleUnavailable."""
    client = OracleClient(url, api_key=api_key, timeout=timeout)
    try:
        client.wait_ready(timeout=ready_timeout)
    except OracleUnavailable as exc:
        client.close()
        raise OracleUnavailable(
            f"the oracle at {url} is not reachable or not ready after {ready_timeout:g} s "
            f"(start it with `python -m oracle_service` or pass --oracle-url)"
        ) from exc
    return client


# -- outputs ----------------------------------------------------------------------------------
def _fmt(value: float, metric: str) -> str:
    if math.isnan(value):
        return "-"
    if metric in ("success_rate", "collision_rate", "agreement"):
        return f"{value:.0%}"
    return f"{value:.2f}"


def format_table(summaries: Sequence[PolicySummary]) -> str:
    """A markdown table of the summaries, one row per policy."""
    header = ["policy", "runs", "episodes", *METRICS.values()]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for s in summaries:
        cells = [s.policy, str(s.runs), str(s.episodes)]
        for metric in METRICS:
            cell = _fmt(getattr(s, metric), metric)
            if metric == "mean_return":
                cell += f" ± {s.std_return:.2f}"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_csv(summaries: Sequence[PolicySummary], path: Path) -> Path:
    fields = [f.name for f in dataclasses.fields(PolicySummary)]
    with Path(path).open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(dataclasses.asdict(s) for s in summaries)
    return Path(path)


def write_episodes_csv(results: Sequence[EpisodeResult], path: Path) -> Path:
    fields = [f.name for f in dataclasses.fields(EpisodeResult) if f.name != "actions"]
    extra = ["success", "agreement", "lane_changes_per_min", "flips_per_min", "actions"]
    with Path(path).open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=fields + extra)
        writer.writeheader()
        for r in results:
            row = {name: getattr(r, name) for name in fields + extra[:-1]}
            row["actions"] = " ".join(ACTION_NAMES[a] for a in r.actions)
            writer.writerow(row)
    return Path(path)


def write_markdown(
    summaries: Sequence[PolicySummary],
    path: Path,
    *,
    env_config: EnvConfig,
    env_origin: str,
    episodes: int,
    seed0: int,
    oracle_url: str,
    runs: Mapping[str, Sequence[Run]],
    prompt: str | None = "full",
    oracle_chain: Sequence[str] | None = None,
    figures: Sequence[Path] = (),
    videos: Sequence[str] = (),
) -> Path:
    path = Path(path)
    lines = [
        f"# Evaluation on {env_config.env_id}",
        "",
        f"- environment: `{env_config.env_id}` ({env_origin})",
        f"- env config: `{env_config.to_json()}`",
        f"- episodes: {episodes} per run, seeds {seed0}..{seed0 + episodes - 1} "
        "(`env.reset(seed=seed0 + k)`), the same for every policy",
        f"- oracle: {oracle_url}, chain {','.join(oracle_chain) if oracle_chain else 'unknown'}, "
        f"prompt {prompt or 'default'} (asked at every decision of every policy)",
    ]
    for policy, policy_runs in runs.items():
        if policy_runs:
            names = ", ".join(f"`{r.path}`" for r in policy_runs)
            lines.append(f"- {policy} runs: {names}")
    lines += [
        "",
        format_table(summaries),
        "",
        "Return: highway-env's reward summed over an episode (± std over episodes). Success: "
        "no collision of the ego in the whole episode; collision rate = 1 - success. Mean "
        "speed: ego speed after each decision, averaged over all decisions. Lane changes: "
        "ego lane index changing between consecutive decisions on the same road segment. "
        "Agreement: share of decisions equal to the oracle's recommendation for that state. "
        "Flips: consecutive decisions FASTER->SLOWER or SLOWER->FASTER. Per-minute figures "
        "are per minute of simulated driving.",
    ]
    rel = [p.relative_to(path.parent) if p.is_relative_to(path.parent) else p for p in figures]
    if rel:
        lines += ["", "## Figures", ""]
        lines += [f"![{p.stem}]({p.as_posix()})" for p in rel]
    if videos:
        lines += ["", "## Videos", ""]
        for v in videos:
            vp = Path(v)
            shown = vp.relative_to(path.parent) if vp.is_relative_to(path.parent) else vp
            lines.append(f"- [{shown.as_posix()}]({shown.as_posix()})")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_figures(
    results: Sequence[EpisodeResult],
    summaries: Sequence[PolicySummary],
    runs: Mapping[str, Sequence[Run]],
    out: Path,
    window: int = 20,
    title: str = "",
) -> list[Path]:
    """Learning curves (when there are runs) and one bar chart per metric."""
    from trainer import plots

    written = []
    with_runs = {policy: [r.path for r in rs] for policy, rs in runs.items() if rs}
    if with_runs:
        curve = plots.plot_learning_curves(
            with_runs, out / "learning_curves.png", window=window, title=title
        )
        if curve is not None:
            written.append(curve)
    values = {m: {s.policy: float(getattr(s, m)) for s in summaries} for m in METRICS}
    errors: dict[str, dict[str, float]] = {}
    for metric, attr in _EPISODE_METRIC.items():
        errors[metric] = {}
        for s in summaries:
            xs = [getattr(r, attr) for r in results if r.policy == s.policy]
            xs = [x for x in xs if not math.isnan(x)]
            errors[metric][s.policy] = statistics.pstdev(xs) if len(xs) > 1 else 0.0
    written += plots.plot_metric_bars(values, errors, METRICS, out, title=title)
    return written


# -- CLI ----------------------------------------------------------------------------------------
@dataclass
class EvalOptions:
    """The options of ``python -m trainer.evaluate`` (``--help`` shows each field's doc)."""

    env: EnvName | None = field(
        default=None,
        metadata=option(
            "the env to evaluate on; runs trained on another env are an error",
            show=lambda _: "the runs' env, else highway",
        ),
    )
    rl: tuple[Path, ...] = field(default=(), metadata=option("runs of policy rl", metavar="RUN"))
    rl_llm: tuple[Path, ...] = field(
        default=(), metadata=option("runs of policy rl+llm", metavar="RUN")
    )
    policies: str | None = field(
        default=None,
        metadata=option(
            "comma-separated subset of rl,llm,rl+llm",
            show=lambda _: "llm plus those given runs",
        ),
    )
    oracle_url: str = field(
        default="http://127.0.0.1:8000", metadata=option("the oracle's URL", env="ORACLE_URL")
    )
    api_key: str | None = field(
        default=None, metadata=option("X-API-Key of the oracle", env="ORACLE_API_KEY")
    )
    oracle_timeout: float = 30.0  # [s] per oracle request
    oracle_wait: float = 5.0  # [s] to wait for the oracle's /ready
    prompt: PromptVariant | None = field(
        default=None,
        metadata=option(
            "prompt variant asked of the oracle",
            show=lambda _: "the rl+llm runs' config.json 'prompt', else full",
        ),
    )
    episodes: int = 20  # episodes per run
    seed0: int = 1000  # episode k uses seed seed0 + k
    videos: int = 1  # film the first N episodes of every policy
    fps: int = 15  # [frames/s] of the videos
    slow: bool = False  # evaluate on highway-v0 (15 Hz simulation), not the runs' fast setting
    env_config: dict[str, Any] | None = field(
        default=None,
        metadata=option(
            'EnvConfig overrides, e.g. \'{"vehicles_density": 1.5, "duration": 40}\'',
            parse=json.loads,
            metavar="JSON",
        ),
    )
    batch: int = 16  # episodes driven side by side (one oracle batch)
    smooth: int = 20  # [episodes] rolling mean of the learning curves
    out: Path | None = field(
        default=None, metadata=option("output directory", show=lambda _: "runs/eval-ENV")
    )

    def __post_init__(self) -> None:
        for name in ("episodes", "batch", "fps", "smooth"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")
        if self.videos < 0:
            raise ValueError(f"--videos must be >= 0, got {self.videos}")
        if self.env_config is not None and not isinstance(self.env_config, dict):
            raise ValueError(f"--env-config must be a JSON object, got {self.env_config!r}")
        self.policy_list()  # raises for a bad --policies

    def policy_list(self) -> list[str]:
        """The policies to evaluate, in ``POLICY_NAMES`` order."""
        if self.policies is None:
            chosen = ["rl"] * bool(self.rl) + ["llm"] + ["rl+llm"] * bool(self.rl_llm)
        else:
            chosen = [p.strip() for p in self.policies.split(",") if p.strip()]
        unknown = [p for p in chosen if p not in POLICY_NAMES]
        if unknown or not chosen:
            raise ValueError(f"--policies {self.policies!r}: choose from {','.join(POLICY_NAMES)}")
        if "rl" in chosen and not self.rl:
            raise ValueError("policy rl needs --rl RUN [RUN ...]")
        if "rl+llm" in chosen and not self.rl_llm:
            raise ValueError("policy rl+llm needs --rl-llm RUN [RUN ...]")
        return [p for p in POLICY_NAMES if p in chosen]


def parse_args(argv: list[str] | None = None) -> EvalOptions:
    """The options of a ``python -m trainer.evaluate`` command line (exit 2 when invalid)."""
    parser = argparse.ArgumentParser(
        prog="python -m trainer.evaluate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(parser, EvalOptions)
    namespace = parser.parse_args(argv)
    try:
        return from_args(EvalOptions, namespace)
    except ValueError as exc:
        parser.error(str(exc))


def _training_prompt(runs: Sequence[Run]) -> str:
    """The prompt variant the shaped runs were trained with (``full`` when none says)."""
    prompts = {run.config.get("prompt") or "full" for run in runs} or {"full"}
    if len(prompts) > 1:
        log.warning("the rl+llm runs were trained with prompts %s; asking with 'full'", prompts)
        return "full"
    return prompts.pop()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    policies = args.policy_list()
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    logging.getLogger("httpx").setLevel(logging.WARNING)  # not a line per oracle request

    try:
        runs: dict[str, list[Run]] = {
            "rl": [load_run(p) for p in args.rl] if "rl" in policies else [],
            "rl+llm": [load_run(p) for p in args.rl_llm] if "rl+llm" in policies else [],
        }
        for policy, policy_runs in runs.items():
            for run in policy_runs:
                if run.shaping is not None and run.shaping != SHAPING_OF[policy]:
                    raise RunError(
                        f"run {run.path} was trained with shaping {run.shaping!r}; policy "
                        f"{policy} needs shaping {SHAPING_OF[policy]!r}"
                    )
        env_config, origin = resolve_env_config(
            runs["rl"] + runs["rl+llm"], args.env, args.slow, args.env_config
        )
        prompt = args.prompt or _training_prompt(runs["rl+llm"])
        out: Path = args.out or Path("runs") / f"eval-{env_config.env}"
        out.mkdir(parents=True, exist_ok=True)
        members: dict[str, list[Policy]] = {}
        for policy in policies:
            if policy == "llm":
                members[policy] = [OraclePolicy()]
            else:
                members[policy] = [DQNPolicy.load(run) for run in runs[policy]]
        client = connect(
            args.oracle_url,
            args.api_key,
            timeout=args.oracle_timeout,
            ready_timeout=args.oracle_wait,
        )
    except (RunError, ValueError, OracleUnavailable) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    log.info(
        "evaluating %s on %s (%s), prompt %r",
        ", ".join(policies),
        env_config.env_id,
        origin,
        prompt,
    )
    with client:
        try:
            chain: list[str] | None = list(client.backend().get("chain", []))
        except OracleRequestFailed as exc:
            log.warning("could not ask the oracle for its chain: %s", exc)
            chain = None
        results = evaluate(
            members,
            env_config,
            args.episodes,
            args.seed0,
            client,
            prompt=prompt,
            videos=args.videos,
            video_dir=out / "videos",
            video=VideoConfig(fps=args.fps),
            batch=args.batch,
        )
    summaries = summarize(results)
    used_runs = {p: rs for p, rs in runs.items() if p in policies}
    title = env_config.env_id
    figures = write_figures(results, summaries, used_runs, out, window=args.smooth, title=title)
    videos = [r.video for r in results if r.video]
    written = [
        write_csv(summaries, out / "results.csv"),
        write_episodes_csv(results, out / "episodes.csv"),
        write_markdown(
            summaries,
            out / "results.md",
            env_config=env_config,
            env_origin=origin,
            episodes=args.episodes,
            seed0=args.seed0,
            oracle_url=args.oracle_url,
            runs=used_runs,
            prompt=prompt,
            oracle_chain=chain,
            figures=figures,
            videos=videos,
        ),
        *figures,
        *(Path(v) for v in videos),
    ]
    print(format_table(summaries))
    print("\nwrote:")
    for path in written:
        print(f"  {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
