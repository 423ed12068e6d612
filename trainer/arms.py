"""The arms a study trains and ``trainer.evaluate`` groups runs into, each defined once.

An :class:`Arm` is a teaching method as a study runs it: the ``TrainConfig`` options its runs
are trained with (the shaping and the teaching fields), the oracle chain they train against
(``{teacher}``: the study's teacher link; None: the arm asks no oracle while training), that
oracle's extra settings, whether each run has its own oracle in async mode, and how the report
shows it (its name, the arms it is compared with, its colour). The registered arms
(:data:`ARMS`):

==============  =====================================================================
``rl``          DQN on highway-env's reward alone
``rl+llm``      the thesis's match term, ``0.7 r_env + 0.3 [a == a_oracle]``
``rl+surrogate``  the same, a fitted surrogate answering first (``cache,surrogate,...``)
``rl+async``    the same in async mode, every run its own oracle (``trainer.study.async_run``)
``rl+placebo``  the match term's form with a uniformly random "teacher" (asks no oracle)
``rl+advice``   potential-based look-back advice
``rl+jsrl``     jump-start: the oracle drives the first :data:`JUMP_START` decisions
``rl+dqfd``     :data:`DEMONSTRATIONS` oracle-driven demonstration steps (DQfD)
``rl+distill``  a distillation loss towards the oracle's action, weight :data:`DISTILL_WEIGHT`
``rl+shield``   a safety shield in training
==============  =====================================================================

A study file changes a registered arm's options, or defines an arm of its own as a combination
(:func:`define`; no code needed)::

    [arm."rl+jsrl"]
    train = { jump_start = 10 }            # a registered arm, its default overridden
    [arm."rl+llm+dqfd+shield"]             # an arm of the study's own
    train = { shaping = "oracle", demonstrations = 2000, shield = true }
    chain = "cache,{teacher}"              # the default for an arm that asks the oracle
    compare = ["rl+llm", "rl"]             # the report's differences: this arm minus each
    oracle = { ORACLE_LLM_TIMEOUT = "30" } # settings of its oracle beyond the chain

A run's ``config.json`` names its arm (``arm``, set by the study) and its method (``method``);
:func:`policy_of` reads them back, for runs written before either too.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from oracle_service.contract.schemas import LINK_NAMES
from trainer.config import TrainConfig

REFERENCE = "llm"  # the teacher driving itself: evaluated beside the arms, never trained
TEACHER = "{teacher}"  # in a chain template: the study's teacher link (claude for a fake)
JUMP_START = 20  # [decisions] rl+jsrl: the oracle drives the first N of an episode at the start
DEMONSTRATIONS = 2000  # [steps] rl+dqfd: oracle-driven steps recorded before training
DISTILL_WEIGHT = 1.0  # rl+distill: lambda_0 of the distillation loss
# TrainConfig fields the study sets for every run itself; an arm may not.
STUDY_FIELDS = frozenset(
    {"env", "timesteps", "seed", "out", "oracle_url", "progress_bar", "teacher", "arm"}
)
# The fields that make a run's method (TrainConfig.method): an arm's, never a study's [train].
METHOD_FIELDS = ("shaping", "jump_start", "demonstrations", "distill_weight", "shield")
_NAME = re.compile(r"[a-z0-9][a-z0-9_+-]*")  # a run directory's name holds it (+ as -)
_TABLE_KEYS = {"train", "chain", "compare", "oracle"}  # of a study file's [arm."<name>"]


@dataclass(frozen=True)
class Arm:
    """One arm: its trainer options, its oracle and its place in the report."""

    name: str  # as tables show it, e.g. "rl+llm"; its runs are <env>-<name, + as ->-s<seed>
    train: Mapping[str, Any] = field(default_factory=dict, hash=False)  # TrainConfig fields
    chain: str | None = None  # the oracle chain its runs train against; None: asks no oracle
    oracle: Mapping[str, str] = field(default_factory=dict, hash=False)  # ORACLE_* settings
    asynchronous: bool = False  # every run its own oracle in async mode (trainer.study.async_run)
    compare: tuple[str, ...] = ()  # the arms the report shows its difference from (this - that)
    llm_teacher: str = ""  # why it needs an LLM teacher ("": any teacher will do)
    envs: tuple[str, ...] | None = None  # the envs it runs on (None: every env)
    color: str | None = None  # in the figures (None: matplotlib's next)

    def __post_init__(self) -> None:
        if not _NAME.fullmatch(self.name) or self.name == REFERENCE:
            raise ValueError(
                f"arm name {self.name!r}: lower-case letters, digits, _, + and -, not "
                f"{REFERENCE!r} (the reference)"
            )
        _check_train(f"arm {self.name}", self.train)
        asks = self.config().asks_oracle
        if self.chain is None and asks:
            raise ValueError(f"arm {self.name} asks the oracle in training: give it a chain")
        if self.chain is not None:
            if not asks and not self.asynchronous:
                raise ValueError(
                    f"arm {self.name} asks no oracle in training (method "
                    f"{self.config().method}); it has no chain, got {self.chain!r}"
                )
            unknown = [link for link in self.links("heuristic") if link not in LINK_NAMES]
            if unknown:
                raise ValueError(
                    f"arm {self.name}: chain {self.chain!r} has unknown link(s) {unknown}; "
                    f"links: {', '.join(LINK_NAMES)}, and {TEACHER} for the study's teacher"
                )
        not_settings = [k for k in self.oracle if not k.startswith("ORACLE_")]
        if not_settings:
            raise ValueError(f"arm {self.name}: oracle settings are ORACLE_*, got {not_settings}")

    @property
    def asks_oracle(self) -> bool:
        """Whether its runs train against an oracle (``rl`` and ``rl+placebo`` do not)."""
        return self.chain is not None

    @property
    def shaping(self) -> str:
        """Its runs' reward term (``TrainConfig.shaping``)."""
        return self.config().shaping

    @property
    def surrogate(self) -> bool:
        """Whether its oracle's chain has the study's fitted surrogate (prepared first)."""
        return not self.asynchronous and "surrogate" in self.links("heuristic")

    def links(self, teacher_link: str) -> list[str]:
        """The links of its chain with the study's teacher link in place ([] without one)."""
        if self.chain is None:
            return []
        return [link.strip() for link in self.chain.replace(TEACHER, teacher_link).split(",")]

    def chain_for(self, teacher_link: str) -> str | None:
        """Its chain with the study's teacher link in place (None: it asks no oracle)."""
        return ",".join(self.links(teacher_link)) if self.chain is not None else None

    def teacher(self, teacher: str, teacher_link: str) -> str | None:
        """Who teaches its runs, in words for config.json: ``heuristic via cache,heuristic``,
        ``fake:assertive via cache,claude``; None for an arm that asks no oracle."""
        chain = self.chain_for(teacher_link)
        if chain is None:
            return None
        return f"{teacher} via {chain}" + (" (async mode)" if self.asynchronous else "")

    def config(self, **fields: Any) -> TrainConfig:
        """The TrainConfig of one of its runs: ``fields`` (the study's), then its own options."""
        return TrainConfig(**{**fields, **self.train})

    def changed(self, table: Mapping[str, Any]) -> Arm:
        """This arm with a study file's ``[arm."<name>"]`` table applied (:func:`define`)."""
        return define(self.name, table, base=self)


def trainable() -> set[str]:
    """The TrainConfig fields an arm may set (all but :data:`STUDY_FIELDS`)."""
    return {f.name for f in dataclasses.fields(TrainConfig)} - STUDY_FIELDS


def _check_train(where: str, train: Mapping[str, Any]) -> None:
    bad = sorted(set(train) - trainable())
    if bad:
        raise ValueError(
            f"{where}: train sets {bad}, not TrainConfig fields an arm may set (the study sets "
            f"{sorted(STUDY_FIELDS)} itself)"
        )


def _registry(*arms: Arm) -> Mapping[str, Arm]:
    return MappingProxyType({arm.name: arm for arm in arms})


_SYNC = f"cache,{TEACHER}"
ARMS: Mapping[str, Arm] = _registry(
    Arm("rl", color="tab:blue"),
    Arm("rl+llm", {"shaping": "oracle"}, _SYNC, compare=("rl", "rl+placebo"), color="tab:green"),
    Arm(
        "rl+surrogate",
        {"shaping": "oracle"},
        f"cache,surrogate,{TEACHER}",
        compare=("rl+llm", "rl"),
        color="tab:purple",
    ),
    Arm(
        "rl+async",
        {"shaping": "oracle"},
        f"cache,surrogate,{TEACHER},heuristic",
        oracle={"ORACLE_CHAIN_MODE": "async"},
        asynchronous=True,
        compare=("rl+llm", "rl"),
        llm_teacher="its oracle asks it in the background",
        # Its bootstrap observations come from surrogate.dataset, which drives the highway.
        envs=("highway",),
        color="tab:red",
    ),
    Arm("rl+placebo", {"shaping": "placebo"}, compare=("rl",), color="tab:gray"),
    Arm("rl+advice", {"shaping": "advice"}, _SYNC, compare=("rl+llm", "rl"), color="tab:olive"),
    Arm("rl+jsrl", {"jump_start": JUMP_START}, _SYNC, compare=("rl+llm", "rl"), color="tab:cyan"),
    Arm(
        "rl+dqfd",
        {"demonstrations": DEMONSTRATIONS},
        _SYNC,
        compare=("rl+llm", "rl"),
        color="tab:brown",
    ),
    Arm(
        "rl+distill",
        {"distill_weight": DISTILL_WEIGHT},
        _SYNC,
        compare=("rl+llm", "rl"),
        color="tab:pink",
    ),
    Arm("rl+shield", {"shield": True}, _SYNC, compare=("rl+llm", "rl"), color="black"),
)
DEFAULT_ARMS = ("rl", "rl+llm", "rl+surrogate")  # a study file without ``arms``


def get(name: str, arms: Mapping[str, Arm] = ARMS) -> Arm:
    """The arm called ``name`` among ``arms``; ValueError naming the known ones otherwise."""
    try:
        return arms[name]
    except KeyError:
        raise ValueError(f"unknown arm {name!r}; known arms: {', '.join(arms)}") from None


def define(name: str, table: Mapping[str, Any], base: Arm | None = None) -> Arm:
    """The arm of a study file's ``[arm."<name>"]`` table (keys ``train``, ``chain``,
    ``compare``, ``oracle``), on top of registered arm ``base`` if given, whose method the
    table may tune but not change; raises ValueError naming what is wrong."""
    where = f'[arm."{name}"]'
    if not isinstance(table, Mapping):
        raise ValueError(f"{where} must be a table, got {table!r}")
    unknown = sorted(set(table) - _TABLE_KEYS)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; known: {sorted(_TABLE_KEYS)}")
    for key, kind in (("train", Mapping), ("oracle", Mapping), ("chain", str), ("compare", list)):
        if key in table and not isinstance(table[key], kind):
            raise ValueError(f"{where} {key} must be a {kind.__name__.lower()}, got {table[key]!r}")
    if "compare" in table and not all(isinstance(a, str) for a in table["compare"]):
        raise ValueError(f"{where} compare must be a list of arm names, got {table['compare']!r}")
    if base is not None and base.asynchronous and {"chain", "oracle"} & set(table):
        raise ValueError(
            f"{where}: the oracle of {name} is its driver's (trainer.study.async_run; its "
            "settings are the study's [async])"
        )
    train = {**(base.train if base else {}), **table.get("train", {})}
    if "net_arch" in train:
        train["net_arch"] = tuple(train["net_arch"])
    _check_train(where, train)
    if base is None and not any(k in train for k in METHOD_FIELDS):
        raise ValueError(
            f"{where}: an arm of the study's own needs train options that make its method "
            f"(any of {', '.join(METHOD_FIELDS)}); or is it a typo of {', '.join(ARMS)}?"
        )
    oracle = table.get("oracle", {})
    try:
        asks = TrainConfig(**train).asks_oracle
        default_chain = _SYNC if asks else None
        arm = Arm(
            name,
            train,
            table.get("chain", base.chain if base else default_chain),
            {**(base.oracle if base else {}), **{k: str(v) for k, v in oracle.items()}},
            asynchronous=base.asynchronous if base else False,
            compare=tuple(table.get("compare", base.compare if base else ("rl+llm", "rl"))),
            llm_teacher=base.llm_teacher if base else "",
            envs=base.envs if base else None,
            color=base.color if base else None,
        )
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from exc
    if base is not None and arm.config().method != base.config().method:
        raise ValueError(
            f"{where}: the train options make it method {arm.config().method}, not "
            f"{base.config().method}: define an arm of the study's own (another name) for that"
        )
    return arm


def catalog(tables: Mapping[str, Any] | None) -> Mapping[str, Arm]:
    """The registered arms with a study file's ``[arm]`` tables applied: a registered name's
    options changed, another name defined (:func:`define`); raises ValueError."""
    if tables is None:
        return ARMS
    if not isinstance(tables, Mapping):
        raise ValueError(f'[arm] must be tables [arm."<name>"], got {tables!r}')
    arms = dict(ARMS)
    for name, table in tables.items():
        arms[name] = define(name, table, base=ARMS.get(name))
    return MappingProxyType(arms)


# config.json of a run written before "arm" and "method" existed: its arm by its shaping.
_BY_SHAPING = {
    "none": "rl",
    "oracle": "rl+llm",
    "match": "rl+llm",
    "placebo": "rl+placebo",
    "advice": "rl+advice",
}


def policy_of(config: Mapping[str, Any]) -> str:
    """The policy ``trainer.evaluate`` groups a run into by its ``config.json``: its ``arm``
    (the study's label), else its ``method``, else, for a config written before either, its
    shaping's arm (``rl`` for ``none``, ``rl+llm`` for ``oracle``); ValueError otherwise."""
    for key in ("arm", "method"):
        if isinstance(config.get(key), str) and config[key]:
            return str(config[key])
    shaping = config.get("shaping", "none")
    if shaping not in _BY_SHAPING:
        raise ValueError(f"config.json has no arm nor method and an unknown shaping {shaping!r}")
    return _BY_SHAPING[shaping]


def base_name(label: str) -> str:
    """The arm of a table label: ``rl+llm`` of ``rl+llm/minimal`` (a prompt variant)."""
    return label.partition("/")[0]


__all__ = [
    "ARMS",
    "DEFAULT_ARMS",
    "REFERENCE",
    "Arm",
    "base_name",
    "catalog",
    "define",
    "get",
    "policy_of",
]
