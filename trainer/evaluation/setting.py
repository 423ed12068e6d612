"""The env of an evaluation: the runs' training ``EnvConfig``, checked, then overridden."""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Mapping, Sequence
from typing import Any

from oracle_service.schemas import ENV_NAMES
from trainer.envs import EnvConfig
from trainer.errors import RunError
from trainer.evaluation.runs import Run

log = logging.getLogger(__name__)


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
