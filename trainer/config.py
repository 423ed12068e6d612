"""``TrainConfig``: one training run's whole configuration, every field a
``python -m trainer.train`` option (the CLI is the config: each default and its doc live once,
on the field). A run's ``config.json`` is its :meth:`TrainConfig.to_dict`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from common.cli import comma_ints, comma_list, option
from oracle_service.contract.schemas import PROMPT_VARIANTS, PromptVariant
from trainer.client import url_list
from trainer.envs import EnvConfig


def _seed(text: str) -> int:
    """``--seed``: an integer, or ``random`` (a fresh one, recorded in config.json)."""
    if text == "random":
        import secrets

        return secrets.randbelow(2**31)
    return int(text)


Shaping = Literal["none", "oracle", "match", "placebo", "advice"]
SHAPING_ALIASES = {"match": "oracle"}  # the thesis's term by the name the teaching study uses


@dataclass
class TrainConfig:
    """One training run; every field is a ``python -m trainer.train`` option (``--help``)."""

    env: EnvConfig = field(default_factory=EnvConfig)  # the env's options: see trainer.envs
    shaping: Shaping = field(
        default="none",
        metadata=option(
            "the reward term (trainer.teaching): oracle (alias match): the thesis's "
            "env_weight * r_env + llm_weight * [a == a_oracle]; placebo: the same with a uniformly "
            "random 'teacher' (no oracle asked); advice: potential-based look-back advice"
        ),
    )
    timesteps: int = 100_000  # env steps in total (over all --n-envs)
    seed: int = field(
        default=0, metadata=option("an integer, or 'random' (drawn and recorded)", parse=_seed)
    )
    n_envs: int = 1  # envs stepped side by side
    overlap: bool | None = field(
        default=None,
        metadata=option(
            "step the envs in subprocesses and take DQN's gradient step while they step; "
            "--no-overlap: SB3's order, one env in this process",
            # Where it measured faster: one unshaped env is faster in this process (the pipe
            # costs more than the overlap saves).
            show=lambda _: "overlap with shaping or --n-envs > 1",
        ),
    )
    out: Path | None = field(
        default=None,
        metadata=option("run directory", show=lambda _: "runs/<env>-<shaping>-s<seed>"),
    )
    # The oracle
    oracle_url: str = field(  # several, comma-separated: requests spread and fail over
        default="http://127.0.0.1:8000",
        metadata=option("the oracle's URL, or several: a,b,c", env="ORACLE_URL", parse=url_list),
    )
    oracle_api_key: str | None = field(
        default=None, metadata=option("X-API-Key of the oracle", env="ORACLE_API_KEY", cli=False)
    )
    oracle_timeout: float = 5.0  # [s] to wait for a prefetched answer before a step goes unshaped
    oracle_required: bool = False  # fail instead of training on env reward alone
    oracle_wait: float = 15.0  # [s] to wait for the oracle's /ready at the start
    prompt: PromptVariant = "full"  # the prompt variant the oracle is asked with
    env_weight: float = 0.7  # weight of highway-env's reward in the shaped reward
    llm_weight: float = 0.3  # weight of [a == a_oracle] in the shaped reward
    # Teaching beyond the reward term (trainer.teaching); each combines with any shaping.
    jump_start: int = field(
        default=0,
        metadata=option(
            "[decisions] jump-start (JSRL): the oracle drives the first N decisions of every "
            "episode, N shrinking linearly to 0 over --teach-fraction of the run"
        ),
    )
    demonstrations: int = field(
        default=0,
        metadata=option(
            "[steps] demonstrations (DQfD): oracle-driven steps recorded before training (one "
            "teacher call each), pretrained on and replayed at a decaying share"
        ),
    )
    demo_pretrain: int = 1000  # [gradient steps] on the demonstrations alone before training
    demo_share: float = 0.25  # share of a batch drawn from the demonstrations at the start
    demo_margin: float = 0.8  # large-margin loss's margin l(a_E, a) for a != a_E (DQfD)
    demo_weight: float = 1.0  # weight of the large-margin loss on demonstration samples
    distill_weight: float = field(
        default=0.0,
        metadata=option(
            "lambda_0 of a distillation loss (LLM4Teach): TD + lambda_t * "
            "cross-entropy(softmax(Q / tau), a_oracle), lambda_t decaying to 0 over "
            "--teach-fraction of the run; 0: off"
        ),
    )
    distill_temperature: float = 1.0  # tau of the distillation loss's softmax(Q / tau)
    teach_fraction: float = 0.5  # share of the run over which jump-start, demo share, lambda decay
    shield: bool = field(
        default=False,
        metadata=option(
            "a safety shield in training: an action the oracle marks unsafe is replaced by its "
            "recommendation (or the safest action); the replay buffer keeps the action executed"
        ),
    )
    teacher: str | None = field(
        default=None,
        metadata=option(
            "who teaches, as config.json records it (a chain, a fake profile, a model)",
            show=lambda _: "the oracle's chain, as its GET /backend reports it",
        ),
    )
    arm: str | None = field(
        default=None,
        metadata=option(
            "the study arm's label this run belongs to (config.json)",
            show=lambda _: "the method, e.g. rl+llm or rl+dqfd+shield",
        ),
    )
    # DQN
    learning_rate: float = 5e-4  # Adam's step size
    exploration_fraction: float = 0.7  # share of the timesteps over which epsilon decays
    exploration_final_eps: float = 0.05  # epsilon after the decay
    net_arch: tuple[int, ...] = field(
        default=(256, 256),
        metadata=option("hidden layer sizes, comma separated", parse=comma_ints, show=comma_list),
    )
    buffer_size: int = 15_000  # [transitions] of the replay buffer
    learning_starts: int = 200  # [steps] before the first gradient step
    batch_size: int = 32  # transitions per gradient step
    gamma: float = 0.8  # discount factor
    target_update_interval: int = field(
        default=50,
        metadata=option("[steps] between target network updates", flag="--target-update"),
    )
    train_freq: int = 1  # [steps] between gradient steps
    gradient_steps: int = 1  # gradient steps each time
    checkpoint_every: int = 10_000  # [steps] between checkpoints (model and replay buffer)
    progress_bar: bool = field(default=True, metadata=option("a progress bar", flag="--progress"))
    progress_every: float = field(
        default=2.0, metadata=option("[s] between writes of progress.json", metavar="SECONDS")
    )

    def __post_init__(self) -> None:
        self.shaping = SHAPING_ALIASES.get(self.shaping, self.shaping)  # type: ignore[assignment]
        if self.shaping not in get_args(Shaping):
            choices = ", ".join(get_args(Shaping))
            raise ValueError(f"shaping must be one of {choices}, got {self.shaping!r}")
        if self.prompt not in PROMPT_VARIANTS:
            raise ValueError(
                f"prompt must be one of {', '.join(PROMPT_VARIANTS)}, got {self.prompt!r}"
            )
        if self.out is None:
            self.out = Path("runs") / f"{self.env.env}-{self.shaping}-s{self.seed}"
        for name in ("timesteps", "n_envs", "buffer_size", "batch_size", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.learning_starts < 0:
            raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts}")
        if not self.progress_every > 0:
            raise ValueError(f"progress_every must be > 0 seconds, got {self.progress_every}")
        for name in ("jump_start", "demonstrations", "demo_pretrain"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("demo_margin", "demo_weight", "distill_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.demo_share < 1:
            raise ValueError(f"demo_share must be in [0, 1), got {self.demo_share}")
        if not 0 < self.teach_fraction <= 1:
            raise ValueError(f"teach_fraction must be in (0, 1], got {self.teach_fraction}")
        if self.shaping == "placebo" and self.asks_oracle:
            raise ValueError(
                "shaping placebo is a control without the teacher's information: it combines "
                "with no aid that asks the oracle (jump_start, demonstrations, distill_weight, "
                "shield)"
            )
        if not self.distill_temperature > 0:
            raise ValueError(f"distill_temperature must be > 0, got {self.distill_temperature}")

    @property
    def run_dir(self) -> Path:
        """``out``, resolved (``runs/<env>-<shaping>-s<seed>`` when it was not given)."""
        return self.out or Path("runs") / f"{self.env.env}-{self.shaping}-s{self.seed}"

    @property
    def asks_oracle(self) -> bool:
        """Whether the run needs the oracle while it trains (placebo asks none)."""
        return (
            self.shaping in ("oracle", "advice")
            or self.jump_start > 0
            or self.demonstrations > 0
            or self.distill_weight > 0
            or self.shield
        )

    @property
    def shaped(self) -> bool:
        """Whether the shaping wrapper sits on the envs (every method but plain ``rl``)."""
        return self.shaping != "none" or self.asks_oracle

    @property
    def method(self) -> str:
        """The teaching method in words: ``rl``, ``rl+llm`` (the thesis's match term),
        ``rl+placebo``, ``rl+advice``, and ``+jsrl``, ``+dqfd``, ``+distill``, ``+shield``."""
        parts = ["rl"]
        parts += {"oracle": ["llm"], "placebo": ["placebo"], "advice": ["advice"]}.get(
            self.shaping, []
        )
        parts += ["jsrl"] * (self.jump_start > 0) + ["dqfd"] * (self.demonstrations > 0)
        parts += ["distill"] * (self.distill_weight > 0) + ["shield"] * self.shield
        return "+".join(parts)

    @property
    def label(self) -> str:
        """The run's arm: ``arm`` when a study set it, else :attr:`method`."""
        return self.arm or self.method

    @property
    def uses_overlap(self) -> bool:
        if self.overlap is not None:
            return self.overlap
        return self.shaped or self.n_envs > 1

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """The config of a :meth:`to_dict` (a run's ``config.json``); raises ValueError."""
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls)} | {"method"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s) {unknown}")
        if isinstance(data.get("env"), dict):
            data["env"] = EnvConfig.from_dict(data["env"])
        if data.get("out") is not None:
            data["out"] = Path(data["out"])
        if isinstance(data.get("net_arch"), list):
            data["net_arch"] = tuple(data["net_arch"])
        if data.get("oracle_api_key") == "***":
            data["oracle_api_key"] = None  # to_dict hides it; ORACLE_API_KEY gives it again
        data.pop("method", None)  # derived (to_dict writes it for the reader)
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["out"] = str(self.run_dir)
        data["oracle_api_key"] = "***" if self.oracle_api_key else None
        data["method"] = self.method
        return data
