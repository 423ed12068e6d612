"""Driving: seeded episodes of every policy, side by side, the oracle asked at each decision
(and, with the shield on, each action passed through :func:`trainer.teaching.shield.shielded`
with the oracle's answer for that state before it is executed)."""

from __future__ import annotations

import logging
import math
import re
import statistics
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from oracle_service.contract.schemas import ACTION_NAMES, MAX_BATCH
from trainer.client import OracleClient
from trainer.envs import EnvConfig, make_env
from trainer.errors import OracleUnavailable
from trainer.evaluation.results import EpisodeResult
from trainer.evaluation.runs import Policy
from trainer.observation import OracleObserver
from trainer.teaching.shield import shielded
from trainer.video import EpisodeRecorder, VideoConfig

log = logging.getLogger(__name__)

FASTER, SLOWER = ACTION_NAMES.index("FASTER"), ACTION_NAMES.index("SLOWER")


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
        self.interventions = 0  # actions the shield replaced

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
            shield_interventions=self.interventions,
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
    shield: bool = False,
) -> list[EpisodeResult]:
    """Drive ``episodes`` seeded episodes (seeds ``seed0..``) with every policy and every run.

    ``policies`` maps a policy name to one :class:`Policy` or several (runs of the policy over
    training seeds, each evaluated on all episodes). ``client`` answers the oracle's
    recommendation of every state. ``prompt`` is the prompt variant asked for (as in
    training; None: the service's default). The first ``videos`` episodes of every policy's
    first run are filmed into ``video_dir/<policy>_seed<seed>.mp4``. Up to ``batch``
    episodes run side by side so that one ``/recommend/batch`` call serves a decision of all.
    ``shield``: every policy's action goes through the shield (the oracle's answer's ``unsafe``
    actions replaced, :func:`trainer.teaching.shield.shielded`), each replacement counted in
    its episode's ``shield_interventions``.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if not 1 <= batch <= MAX_BATCH:
        raise ValueError(f"batch must be in 1..{MAX_BATCH} episodes, got {batch}")
    if videos < 0:
        raise ValueError(f"videos must be >= 0, got {videos}")
    if videos and video_dir is None:
        raise ValueError(f"videos={videos} needs a video_dir")
    members_of = {
        name: [members] if not isinstance(members, Sequence) else list(members)
        for name, members in policies.items()
    }
    for name, members in members_of.items():
        if not members:
            raise ValueError(f"policy {name!r} has no model to evaluate")
    _check_spaces([m for members in members_of.values() for m in members], env_config)
    drive = _Drive(
        env_config,
        episodes,
        seed0,
        client,
        prompt,
        videos,
        video_dir,
        video or VideoConfig(),
        batch,
        shield,
    )
    return [
        result
        for name, members in members_of.items()
        for index, member in enumerate(members)
        for result in drive.member(name, index, member)
    ]


def _check_spaces(members: Sequence[Policy], env_config: EnvConfig) -> None:
    """Raise if a member was trained on other spaces than the evaluation env has."""
    probe = make_env(env_config)
    try:
        for member in members:
            check = getattr(member, "check_spaces", None)
            if check is not None:
                check(probe.observation_space, probe.action_space)
    finally:
        probe.close()


@dataclass
class _Drive:
    """The settings of one :func:`evaluate` call, and the episodes it drives with them."""

    env_config: EnvConfig
    episodes: int
    seed0: int
    client: OracleClient
    prompt: str | None
    videos: int
    video_dir: Path | None
    video: VideoConfig
    batch: int
    shield: bool = False

    def member(self, name: str, index: int, member: Policy) -> list[EpisodeResult]:
        """All the episodes of one member (run) of policy ``name``, ``batch`` at a time."""
        started = time.perf_counter()
        results: list[EpisodeResult] = []
        finished = 0
        for start in range(0, self.episodes, self.batch):
            chunk = self._start(name, index, member, start)
            while active := [e for e in chunk if not e.done]:
                self._decide(name, member, active)
                for episode in (e for e in active if e.done):
                    finished += 1
                    self._log_end(name, member, episode, finished, started)
            results += [self._finish(name, member, episode) for episode in chunk]  # seed order
        return results

    def _start(self, name: str, index: int, member: Policy, start: int) -> list[_Episode]:
        chunk = []
        for k in range(start, min(start + self.batch, self.episodes)):
            film = f"{name} ({member.name})" if index == 0 and k < self.videos else None
            chunk.append(_Episode(self.env_config, self.seed0 + k, self.prompt, film, self.video))
        return chunk

    def _decide(self, name: str, member: Policy, active: list[_Episode]) -> None:
        """One decision of every active episode: ask the oracle, ask the policy, step."""
        answers = _recommend(self.client, [e.body() for e in active])
        actions = member.act(np.stack([e.obs for e in active]), answers)
        if len(actions) != len(active):
            raise RuntimeError(
                f"policy {name} ({member.name}) gave {len(actions)} actions for "
                f"{len(active)} states"
            )
        for episode, action, answer in zip(active, actions, answers, strict=True):
            a = int(action)
            if not 0 <= a < len(ACTION_NAMES):
                raise RuntimeError(f"policy {name} ({member.name}) chose action {action!r}")
            if self.shield:
                executed = shielded(a, answer)
                episode.interventions += executed != a
                a = executed
            episode.step(a, int(answer["action"]))

    def _finish(self, name: str, member: Policy, episode: _Episode) -> EpisodeResult:
        path = None
        if episode.recorder is not None and self.video_dir is not None:
            path = Path(self.video_dir) / f"{slug(name)}_seed{episode.seed}.mp4"
        return episode.result(name, member.name, path)

    def _log_end(
        self, name: str, member: Policy, episode: _Episode, finished: int, started: float
    ) -> None:
        log.info(
            "%s (%s): episode %d/%d (seed %d) return %.2f, %s, %.0f s",
            name,
            member.name,
            finished,
            self.episodes,
            episode.seed,
            episode.env_return,
            "COLLISION" if episode.crashed else "no collision",
            time.perf_counter() - started,
        )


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
