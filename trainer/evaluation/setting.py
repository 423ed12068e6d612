"""The env of an evaluation: the runs' training ``EnvConfig`` or a named preset, then overridden."""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Mapping, Sequence
from typing import Any

from oracle_service.contract.schemas import ENV_NAMES
from trainer.envs import EnvConfig
from trainer.envs import preset as named_preset
from trainer.errors import RunError
from trainer.evaluation.runs import Run

log = logging.getLogger(__name__)


def resolve_env_config(
    runs: Sequence[Run],
    env: str | None = None,
    slow: bool = False,
    overrides: Mapping[str, Any] | None = None,
    preset: str | None = None,
) -> tuple[EnvConfig, str]:
    """The ``EnvConfig`` to evaluate on and a sentence saying where it comes from.

    The named ``preset`` (``trainer.envs.PRESETS``) if given, else the runs' training config
    (the first run's when they differ: the differences are logged), else ``EnvConfig``
    defaults for ``env``; then ``overrides`` (``EnvConfig`` fields); ``slow`` sets
    ``fast=False`` (``highway-v0``). All runs must have been trained on the same env name, the
    one of ``env`` and of the preset (a :class:`RunError` otherwise).
    """
    if env is not None and env not in ENV_NAMES:
        raise ValueError(f"env must be one of {', '.join(ENV_NAMES)}, got {env!r}")
    base = named_preset(preset) if preset is not None else None
    if base is not None and env is not None and base.env != env:
        raise ValueError(f"--env {env!r} contradicts --preset {preset!r}, a {base.env} setting")
    _check_env_names(runs, env, base.env if base is not None else None, preset)
    if base is not None:
        data = dataclasses.asdict(base)
        origin = f"the {preset} preset"
    elif runs:
        first = runs[0]
        _log_differences(runs)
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


def _check_env_names(
    runs: Sequence[Run], env: str | None, preset_env: str | None, preset: str | None
) -> None:
    """Raise :class:`RunError` unless every run was trained on ``env`` and the preset's env."""
    for run in runs:
        trained = run.env_config.env
        if env is not None and trained != env:
            raise RunError(f"run {run.path} was trained on {trained!r}, not --env {env!r}")
        if preset_env is not None and trained != preset_env:
            raise RunError(
                f"run {run.path} was trained on {trained!r}; the {preset} preset is {preset_env!r}"
            )
        if trained != runs[0].env_config.env:
            raise RunError(
                f"runs {runs[0].path} and {run.path} were trained on different envs "
                f"({runs[0].env_config.env!r}, {trained!r})"
            )


def _log_differences(runs: Sequence[Run]) -> None:
    """Warn about runs trained with other env settings than the first (which is evaluated)."""
    first = runs[0]
    for run in runs[1:]:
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
