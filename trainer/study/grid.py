"""The grid of a study: one :class:`RunSpec` per env, arm, seed (and prompt variant), each
resolved to the ``TrainConfig`` of its run from the study's ``[train]`` and its arm's options."""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from oracle_service.contract.schemas import ENV_NAMES
from trainer.arms import Arm
from trainer.config import TrainConfig
from trainer.envs import EnvConfig
from trainer.study.errors import StudyError

SETTINGS = ("train", "dilu")  # "train": the runs' training EnvConfig; "dilu": the preset


def slug(arm: str) -> str:
    return arm.replace("+", "-")


@dataclass(frozen=True)
class RunSpec:
    """One training run of the grid."""

    env: str
    definition: Arm  # its arm (trainer.arms): trainer options, oracle, report label
    seed: int
    timesteps: int
    train: Mapping[str, Any]  # the study's [train]: TrainConfig fields of every run
    env_config: EnvConfig
    evaluate: Mapping[str, int]  # setting -> episodes
    teacher: str | None = None  # who teaches it, in words (config.json); None: no oracle
    prompt: str | None = None  # the prompt variant, when the study compares several

    @property
    def arm(self) -> str:
        return self.definition.name

    @property
    def label(self) -> str:
        """The arm as tables show it: ``rl+llm``, or ``rl+llm/minimal`` per prompt variant."""
        return self.arm if self.prompt is None else f"{self.arm}/{self.prompt}"

    @property
    def name(self) -> str:
        variant = f"-{self.prompt}" if self.prompt is not None else ""
        return f"{self.env}-{slug(self.arm)}{variant}-s{self.seed}"

    def config(self, out: Path, oracle_url: str | None) -> TrainConfig:
        """Its TrainConfig: the study's ``[train]``, its arm's options on top, then the
        study's own fields (env, steps, seed, prompt variant, arm label and teacher)."""
        fields = {**self.train, **self.definition.train}
        if self.prompt is not None:
            fields["prompt"] = self.prompt
        if oracle_url is not None:
            fields["oracle_url"] = oracle_url
        return TrainConfig(
            env=self.env_config,
            timesteps=self.timesteps,
            seed=self.seed,
            out=out,
            progress_bar=False,
            teacher=self.teacher,
            arm=self.label,
            **fields,
        )


def _check_keys(where: str, table: Mapping[str, Any], known: Collection[str]) -> None:
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise StudyError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")


def _ints(where: str, value: Any) -> list[int]:
    if not isinstance(value, list) or not value or not all(isinstance(v, int) for v in value):
        raise StudyError(f"{where} must be a non-empty list of integers, got {value!r}")
    if len(set(value)) != len(value):
        raise StudyError(f"{where} has repeated seeds: {value!r}")
    return list(value)


@dataclass(frozen=True)
class Teaching:
    """What every run of a study shares beyond its env: ``[train]``, the prompt variants, and
    the teacher (``teacher`` as the study names it, ``link`` the oracle link that asks it)."""

    train: Mapping[str, Any]
    prompts: tuple[str, ...] | None
    teacher: str
    link: str


def env_runs(
    env: str,
    table: Mapping[str, Any],
    arms: Sequence[Arm],
    teaching: Teaching,
    known_arms: Collection[str],
) -> list[RunSpec]:
    """The runs of ``[env.<env>]`` (``table``) for the study's ``arms``; ``known_arms``: the
    names its per-arm tables may use."""
    where = f"[env.{env}]"
    if env not in ENV_NAMES:
        raise StudyError(f"{where}: the key must be an env name ({', '.join(ENV_NAMES)})")
    if not isinstance(table, dict):
        raise StudyError(f"{where} must be a table")
    _check_keys(where, table, {"seeds", "timesteps", "config", "evaluate", "arms", "arm"})
    config = dict(table.get("config", {}))
    if config.get("env", env) != env:
        raise StudyError(f"{where}: config.env is {config['env']!r}, not {env!r}")
    try:
        env_config = EnvConfig.from_dict({**config, "env": env})
    except (TypeError, ValueError) as exc:
        raise StudyError(f"{where} config: {exc}") from exc
    evaluate = dict(table.get("evaluate", {"train": 50}))
    _check_keys(f"{where} evaluate", evaluate, set(SETTINGS))
    for setting, episodes in evaluate.items():
        if not isinstance(episodes, int) or episodes < 0:
            raise StudyError(f"{where} evaluate.{setting} must be an integer >= 0")
    if evaluate.get("dilu") and env != "highway":
        raise StudyError(f"{where}: the dilu setting is a highway setting")
    evaluate = {s: n for s, n in evaluate.items() if n > 0}
    env_arms = table.get("arms", [arm.name for arm in arms])
    per_arm = table.get("arm", {})
    _check_keys(f"{where} arm", per_arm, known_arms)
    runs = []
    for arm in (a for a in arms if a.name in env_arms):
        if arm.envs is not None and env not in arm.envs:
            raise StudyError(
                f"{where}: {arm.name} is a {' and '.join(arm.envs)} arm; leave it out of "
                f"{env}'s arms"
            )
        own = per_arm.get(arm.name, {})
        _check_keys(f'{where} arm."{arm.name}"', own, {"seeds", "timesteps"})
        seeds = _ints(f"{where} seeds", own.get("seeds", table.get("seeds", [0])))
        timesteps = own.get("timesteps", table.get("timesteps", 50_000))
        if not isinstance(timesteps, int) or timesteps < 1:
            raise StudyError(f"{where} timesteps must be a positive integer, got {timesteps!r}")
        # An arm that asks no oracle is the same run whatever the prompt.
        prompts = teaching.prompts if arm.asks_oracle else None
        teacher = arm.teacher(teaching.teacher, teaching.link)
        for seed in seeds:
            for prompt in prompts or (None,):
                run = RunSpec(env, arm, seed, timesteps, teaching.train, env_config, evaluate,
                              teacher, prompt)  # fmt: skip
                try:
                    run.config(Path("runs"), None)
                except (TypeError, ValueError) as exc:
                    raise StudyError(f"{where} arm {arm.name}: {exc}") from exc
                runs.append(run)
    # The order runs start in: env by env, seed by seed, the arms of one seed together, so
    # that a study stopped half-way has comparable arms.
    order = {seed: i for i, seed in enumerate(sorted({r.seed for r in runs}))}
    position = {arm.name: i for i, arm in enumerate(arms)}
    return sorted(runs, key=lambda r: (order[r.seed], position[r.arm]))
