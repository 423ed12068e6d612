"""Scene → prompt: the thesis's three-part prompts for the highway and the roundabout.

A :class:`Prompt` has a static ``system`` part (basic info, task description, rules and actions:
the same for every scene of one env and variant, so providers can cache it) and a ``user`` part
(the scene description, the safety-verification attention points, the last action and the
answer format ``Final decision: <final decision>``). The env's texts live in
:mod:`~oracle_service.domain.prompts.highway` and :mod:`~oracle_service.domain.prompts.roundabout`.
Both round their numbers (distances to 1 m, speeds to 0.5 m/s, times to 0.1 s, the highway's times
computed from the rounded distances and speeds; see :mod:`~oracle_service.domain.prompts._format`)
so that near-identical scenes share one text, one ``prompt_id`` and one cache entry.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from oracle_service.contract.schemas import ENV_NAMES, PROMPT_VARIANTS
from oracle_service.domain.prompts import highway, roundabout
from oracle_service.domain.scene import Scene

_DESCRIPTIONS = {
    "full": "the thesis's prompt: basic info and rules, scene description, safety-verification "
    "attention points, last action and answer format",
    "no_verification": "the full prompt without the safety-verification attention points "
    "(still the last action and the answer format)",
    "minimal": "a short prompt: the actions, the scene's numbers, the last action and the answer "
    "format, no rules or attention points",
}

_ENVS: dict[str, tuple[dict[str, str], Callable[[Scene, str], str]]] = {
    "highway": (highway.SYSTEM, highway.build_user),
    "roundabout": (roundabout.SYSTEM, roundabout.build_user),
}


def _require(what: str, keys: Iterable[str], names: tuple[str, ...]) -> None:
    """Refuse to import when a table keyed by one of schemas' name lists does not cover it."""
    if set(keys) != set(names):  # pragma: no cover - a broken edit
        raise ImportError(f"{what} cover {sorted(keys)}, not schemas' {list(names)}")


_require("prompt envs", _ENVS, ENV_NAMES)
_require("variant descriptions", _DESCRIPTIONS, PROMPT_VARIANTS)
for _env, (_systems, _) in _ENVS.items():
    _require(f"{_env} system texts", _systems, PROMPT_VARIANTS)


@dataclass(frozen=True, slots=True)
class Prompt:
    env: str
    variant: str
    system: str  # static: basic info, task description, rules (cacheable per env + variant)
    user: str  # the scene, the attention points, the last action and the answer format

    @property
    def text(self) -> str:
        """What a single-string backend sends: the system part, a blank line, the user part."""
        return f"{self.system}\n\n{self.user}"


def build_prompt(scene: Scene, variant: str = "full") -> Prompt:
    """The prompt of ``scene`` in ``variant``; ``ValueError`` names an unknown variant or env."""
    if variant not in _DESCRIPTIONS:
        expected = list(PROMPT_VARIANTS)
        raise ValueError(f"unknown prompt variant {variant!r}; expected one of {expected}")
    try:
        systems, build_user = _ENVS[scene.env]
    except KeyError:
        raise ValueError(
            f"no prompt for env {scene.env!r}; expected one of {list(_ENVS)}"
        ) from None
    return Prompt(scene.env, variant, systems[variant], build_user(scene, variant))


def prompt_id(model: str, prompt: Prompt) -> str:
    """``"sha256:" + hex`` over the model, the variant and the text, each length-prefixed."""
    digest = hashlib.sha256()
    for part in (model, prompt.variant, prompt.text):
        data = part.encode()
        digest.update(len(data).to_bytes(8, "big"))
        digest.update(data)
    return "sha256:" + digest.hexdigest()


def describe_variants() -> dict[str, str]:
    """Variant → one-line description, in the wire contract's ``PROMPT_VARIANTS`` order."""
    return {name: _DESCRIPTIONS[name] for name in PROMPT_VARIANTS}


__all__ = ["Prompt", "build_prompt", "describe_variants", "prompt_id"]
