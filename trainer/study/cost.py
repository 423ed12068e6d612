"""What a run's teacher calls would cost, and how long they would take, with Claude as teacher.

Offline the teacher is free (the heuristic, instant; or a fake LLM), so a run's wall time and
spend say nothing about an LLM. This module prices the teacher calls a run made as if each had
been a request of the oracle's ``claude`` link (:mod:`oracle_service.backends.claude`):

* **Prompts**: the real requests. Observations sampled from the env (:func:`sample_observations`)
  go through the oracle's own path, :meth:`Query.of <oracle_service.backends.base.Query.of>`
  (scene, prompt) and :meth:`ClaudeLink.request_params
  <oracle_service.backends.claude.ClaudeLink.request_params>`; :func:`measure` counts the system
  block marked ``cache_control`` as the static part and the user message as the per-request part.
* **Tokens**: :func:`count_tokens`, an approximation (:data:`TOKEN_METHOD`).
* **Prices**: :func:`oracle_service.pricing.price_for` (model prefix, ``ORACLE_PRICES``-style
  overrides), costed by :meth:`oracle_service.budget.Price.cost`, the budget ledger's own.
* **Prompt cache**: Anthropic caches a prefix only from a minimum length on
  (:attr:`TeacherModel.min_cache_tokens`); below it the static part is billed as plain input.
  A cached prefix lives 5 minutes from its *last use*, and a training run calls far more often,
  so it is written at the start only: at most once per request in the first wave of
  ``concurrency`` concurrent requests (those that arrive before it exists), read afterwards.
* **Output** is counted at ``max_tokens`` per call (``ORACLE_LLM_MAX_TOKENS``): an upper bound.
* **Time** = calls x latency / concurrency: the teacher's share of the wall time, with
  ``concurrency`` requests always in flight. The trainer keeps as many in flight as it steps
  envs (one per env, prefetched a step ahead), so for a run with ``n_envs`` envs use
  :meth:`TeacherModel.for_envs`; ``/label`` jobs keep ``ORACLE_LABEL_CONCURRENCY``.

Neither the format reminder (a second turn after an unparsable answer, rare) nor the few tokens
of message framing are counted.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from oracle_service import heuristic
from oracle_service.backends.base import Query
from oracle_service.backends.claude import ClaudeLink
from oracle_service.backends.llm import LLMOptions
from oracle_service.budget import Price, Usage
from oracle_service.pricing import DEFAULT_PRICES, price_for
from oracle_service.scene import analyse
from oracle_service.schemas import ACTION_NAMES, PROMPT_VARIANTS, Observation
from oracle_service.settings import DEFAULT_CLAUDE_MODEL, Settings
from trainer.envs import EnvConfig, make_env
from trainer.observation import OracleObserver

CHARS_PER_TOKEN = 3.5  # Anthropic's stated average for English text
TOKEN_METHOD = (
    f"tokens = ceil(characters / {CHARS_PER_TOKEN:g}), Anthropic's stated average for English "
    "text: the anthropic SDK ships no offline tokenizer and its count_tokens endpoint needs the "
    "network, so this is an estimate, not measured against Claude's tokenizer on these "
    "number-heavy prompts (and tokenizers differ between Claude generations)"
)


def _setting_default(name: str) -> Any:
    """The oracle's default for a setting, without reading the environment."""
    return Settings.model_fields[name].default


def count_tokens(text: str) -> int:
    """The token count of ``text`` by :data:`TOKEN_METHOD`."""
    return math.ceil(len(text) / CHARS_PER_TOKEN)


def sample_observations(
    env_config: EnvConfig, n: int = 200, seed: int = 0, prompt: str = "full"
) -> list[dict[str, Any]]:
    """``n`` wire-contract ``/recommend`` bodies from the states of seeded episodes (episode
    ``k`` is ``reset(seed=seed + k)``) driven by the heuristic teacher, each body as the trainer
    sends it: its ``prompt`` variant and, after the first step of an episode, the action just
    taken as ``last_action``."""
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    env = make_env(env_config)
    observer = OracleObserver(env)
    bodies: list[dict[str, Any]] = []
    try:
        for episode in range(n):  # every episode gives at least one body
            env.reset(seed=seed + episode)
            last: str | None = None
            done = False
            while not done and len(bodies) < n:
                body = observer.observe(last)
                body["prompt"] = prompt
                bodies.append(body)
                action = int(heuristic.decide(analyse(Observation.model_validate(body))).action)
                _, _, terminated, truncated, _ = env.step(action)
                last = ACTION_NAMES[action]
                done = terminated or truncated
            if len(bodies) >= n:
                break
    finally:
        env.close()
    return bodies


@dataclass(frozen=True)
class PromptTokens:
    """The measured size of one env's prompts in one variant."""

    env: str  # the env of the observations
    static: int  # tokens of the cached part: the system block marked cache_control
    dynamic_mean: float  # mean tokens of the per-request part: the user message
    samples: int  # observations measured
    prompt: str  # the prompt variant
    method: str  # how tokens were counted (TOKEN_METHOD)


def _claude_link(max_tokens: int = 300) -> ClaudeLink:
    """A ``claude`` link built as the oracle builds it, for its request-building code only
    (no key, no ledger: it never sends)."""
    return ClaudeLink(
        model_name=DEFAULT_CLAUDE_MODEL,
        price=price_for(DEFAULT_CLAUDE_MODEL, default=DEFAULT_PRICES["claude"]),
        ledger=None,
        limiter=asyncio.Semaphore(1),
        options=LLMOptions(max_tokens=max_tokens),
    )


def claude_request(observation: Observation, link: ClaudeLink | None = None) -> dict[str, Any]:
    """The Messages API parameters the ``claude`` link sends for ``observation``."""
    link = link or _claude_link()
    prompt = Query.of(observation, link.model).prompt
    return link.request_params(prompt.system, [{"role": "user", "content": prompt.user}])


def split_request(params: dict[str, Any]) -> tuple[str, list[str]]:
    """(the cached prefix's text, the texts after it) of Messages API parameters: the system
    blocks up to the last one marked ``cache_control``, then the other blocks and messages."""
    blocks = params["system"]
    marked = [i for i, block in enumerate(blocks) if "cache_control" in block]
    end = marked[-1] + 1 if marked else 0
    cached = "".join(block["text"] for block in blocks[:end])
    rest = [block["text"] for block in blocks[end:]]
    for message in params["messages"]:
        content = message["content"]
        rest.extend([content] if isinstance(content, str) else [b["text"] for b in content])
    return cached, rest


def measure(observations: Iterable[dict[str, Any]], prompt: str = "full") -> PromptTokens:
    """Tokens of the Claude requests for ``observations`` (bodies, asked in variant ``prompt``):
    the static (cached) part, the same for all of one env and variant, and the mean of the rest.
    """
    if prompt not in PROMPT_VARIANTS:
        raise ValueError(f"unknown prompt variant {prompt!r}; expected one of {PROMPT_VARIANTS}")
    link = _claude_link()
    statics: set[str] = set()
    envs: set[str] = set()
    dynamic: list[int] = []
    for body in observations:
        observation = Observation.model_validate({**body, "prompt": prompt})
        cached, rest = split_request(claude_request(observation, link))
        statics.add(cached)
        envs.add(observation.env)
        dynamic.append(sum(count_tokens(text) for text in rest))
    if not dynamic:
        raise ValueError("no observations to measure")
    if len(statics) != 1:
        raise ValueError(
            f"the observations have {len(statics)} different static prompt parts (envs "
            f"{sorted(envs)}); measure one env at a time"
        )
    return PromptTokens(
        env=envs.pop(),
        static=count_tokens(statics.pop()),
        dynamic_mean=sum(dynamic) / len(dynamic),
        samples=len(dynamic),
        prompt=prompt,
        method=TOKEN_METHOD,
    )


@dataclass(frozen=True)
class TeacherModel:
    """The LLM teacher the counterfactual assumes."""

    model: str = DEFAULT_CLAUDE_MODEL  # the oracle's default Claude model; priced by prefix
    # [s] per call: about a second to the first token of a Sonnet model on a prompt of a few
    # hundred tokens, plus a few tens of tokens of a short "Final decision" answer; the latency
    # the project's LLM load benchmark assumes too (benchmarks.llm_budget --latency 1.5). An
    # answer that reasons up to max_tokens takes seconds longer.
    latency_s: float = 1.5
    concurrency: int = _setting_default("llm_concurrency")  # requests in flight at once
    max_tokens: int = _setting_default("llm_max_tokens")  # output tokens counted per call
    # The shortest prefix Anthropic caches for Sonnet models (1,024 tokens; 512 to 4,096 by
    # model): a shorter cache_control block is billed as plain input, without an error.
    min_cache_tokens: int = 1024

    def __post_init__(self) -> None:
        if not self.latency_s >= 0.0:
            raise ValueError(f"latency_s must be >= 0, got {self.latency_s!r}")
        for name in ("concurrency", "max_tokens"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.min_cache_tokens < 0:
            raise ValueError(f"min_cache_tokens must be >= 0, got {self.min_cache_tokens!r}")

    @classmethod
    def for_envs(cls, n_envs: int, **fields: Any) -> TeacherModel:
        """The teacher as a run stepping ``n_envs`` envs sees it: one request in flight per env,
        at most the oracle's ``ORACLE_LLM_CONCURRENCY``."""
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        limit = fields.pop("concurrency", _setting_default("llm_concurrency"))
        return cls(concurrency=min(n_envs, limit), **fields)

    def price(self, prices: dict[str, Price] | None = None) -> Price:
        """The model's price: ``prices`` (by model prefix) over the oracle's table, as the
        oracle prices the claude link."""
        return price_for(self.model, prices, default=DEFAULT_PRICES["claude"])


@dataclass(frozen=True)
class Counterfactual:
    """A run's teacher calls as Claude requests: time, cost and the tokens behind the cost."""

    calls: int
    time_s: float  # [s] calls x latency / concurrency
    cost_usd: float
    input_tokens: float  # billed at the input price: the per-request parts (+ static uncached)
    cache_read_tokens: float
    output_tokens: float  # calls x max_tokens (an upper bound)
    cache_writes: int  # requests that write the static part to the prompt cache
    cached: bool  # whether the static part is long enough for the prompt cache


def counterfactual(
    calls: int,
    tokens: PromptTokens,
    teacher: TeacherModel | None = None,
    prices: dict[str, Price] | None = None,
) -> Counterfactual:
    """``calls`` teacher calls of ``tokens``' prompts as requests to ``teacher`` (default
    :class:`TeacherModel`), priced from ``prices`` over the oracle's table."""
    if calls < 0:
        raise ValueError(f"calls must be >= 0, got {calls}")
    teacher = teacher or TeacherModel()
    cached = tokens.static >= teacher.min_cache_tokens
    writes = min(calls, teacher.concurrency) if cached else 0
    cache_read = (calls - writes) * tokens.static if cached else 0
    uncached = calls * (tokens.dynamic_mean + (0 if cached else tokens.static))
    output = calls * teacher.max_tokens
    usage = Usage(
        input_tokens=round(uncached),
        output_tokens=output,
        cache_write_tokens=writes * tokens.static,
        cache_read_tokens=cache_read,
    )
    return Counterfactual(
        calls=calls,
        time_s=calls * teacher.latency_s / teacher.concurrency,
        cost_usd=teacher.price(prices).cost(usage),
        input_tokens=float(uncached),
        cache_read_tokens=float(cache_read),
        output_tokens=float(output),
        cache_writes=writes,
        cached=cached,
    )


def _per_mtok(price: Price, kind: str) -> float:
    """USD per million tokens of one ``Usage`` field, as the ledger's Price.cost charges it."""
    return price.cost(Usage(**{kind: 1_000_000}))


def describe(
    teacher: TeacherModel | None = None,
    prices: dict[str, Price] | None = None,
    tokens: Iterable[PromptTokens] = (),
) -> str:
    """The paragraph a report prints under its cost table: how the numbers were made, and for
    each of ``tokens`` the prompt sizes measured and whether their static part is cached."""
    teacher = teacher or TeacherModel()
    price = teacher.price(prices)
    rates = ", ".join(
        f"{what} ${_per_mtok(price, kind):.2f}"
        for what, kind in (
            ("input", "input_tokens"),
            ("cache write", "cache_write_tokens"),
            ("cache read", "cache_read_tokens"),
            ("output", "output_tokens"),
        )
    )
    return (
        "Cost and time are counterfactual: offline the teacher is free (the heuristic, "
        "instant; or a fake LLM on loopback, at a latency the study sets), so each teacher "
        "call a run made is priced as the Claude request the oracle's "
        f"claude link would send for it, to {teacher.model} ({rates} per million tokens, from "
        "oracle_service/pricing.py). Input tokens are counted on the real prompts of sampled "
        f"observations, built by the oracle's own prompt code; {TOKEN_METHOD}. The static "
        "system part is sent with cache_control: it is read from Anthropic's prompt cache at "
        "the cache-read price when it has at least "
        f"{teacher.min_cache_tokens:,} tokens (the shortest prefix Anthropic caches for Sonnet "
        "models), written by the first wave of concurrent requests (a cache entry lives 5 "
        "minutes from its last use, far longer than the gap between calls), and billed as "
        "plain input otherwise; the per-request part is billed as input. Output is counted "
        f"at max_tokens = {teacher.max_tokens} per call (ORACLE_LLM_MAX_TOKENS), an upper "
        "bound. Time is calls x latency / concurrency with a stated latency of "
        f"{teacher.latency_s:g} s per call (a typical time for a short answer) and "
        f"{teacher.concurrency} call(s) in flight (a run keeps one in flight per env it "
        "steps); it is the teacher's share of a run's wall time, not counting the training."
        + "".join(f" {_sizes(t, teacher)}" for t in tokens)
    )


def _sizes(tokens: PromptTokens, teacher: TeacherModel) -> str:
    billed = (
        "read from the cache"
        if tokens.static >= teacher.min_cache_tokens
        else "too short for the cache, so billed as plain input"
    )
    return (
        f"The {tokens.env} prompt ({tokens.prompt}): {tokens.static} static tokens ({billed}) "
        f"and {tokens.dynamic_mean:.0f} per request on average, over {tokens.samples} "
        "observations."
    )


METHOD = describe()

__all__ = [
    "METHOD",
    "TOKEN_METHOD",
    "Counterfactual",
    "PromptTokens",
    "TeacherModel",
    "claude_request",
    "count_tokens",
    "counterfactual",
    "describe",
    "measure",
    "sample_observations",
    "split_request",
]
