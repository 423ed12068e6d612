"""What a run's teacher calls would cost, and how long they would take, with Claude as teacher.

Offline the teacher is free (the heuristic, instant; or a fake LLM), so a run's wall time and
spend say nothing about an LLM. This module prices the teacher calls a run made as if each had
been a request of the oracle's ``claude`` link, asking an oracle over HTTP for everything the
oracle knows (:func:`teacher_oracle` starts one, with the teacher's model), never its code:

* **Observations**: :func:`sample_observations` drives seeded episodes by the oracle's answers
  (``POST /recommend`` on its ``heuristic`` chain), each body as the trainer sends it.
* **Prompts**: ``POST /prompt`` gives the system and the user text the oracle builds for an
  observation. The ``claude`` link sends the system text as one block marked ``cache_control``
  and the user text as the message (a test holds this against the requests a fake Anthropic
  server receives), so :func:`measure` counts the system text as the static part and the user
  text as the per-request part.
* **Tokens**: :func:`count_tokens`, an approximation (:data:`TOKEN_METHOD`).
* **Prices**: the ``claude`` link's price in ``GET /backend`` (:func:`claude_price`): the
  model's rates as the oracle's budget charges them (``ORACLE_PRICES`` over its table, by model
  prefix).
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

import contextlib
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from oracle_service.contract.schemas import ACTION_NAMES, PROMPT_VARIANTS, BackendState, LinkPrice
from trainer.client import OracleClient
from trainer.envs import EnvConfig, make_env
from trainer.observation import OracleObserver
from trainer.oracle_process import local_oracle

# The oracle's defaults for the settings the counterfactual reads (tests/study/test_cost.py
# holds them equal to its Settings): ORACLE_CLAUDE_MODEL, ORACLE_LLM_CONCURRENCY,
# ORACLE_LLM_MAX_TOKENS.
ORACLE_CLAUDE_MODEL = "claude-sonnet-5-5"
ORACLE_LLM_CONCURRENCY = 8
ORACLE_LLM_MAX_TOKENS = 300

CHARS_PER_TOKEN = 3.5  # Anthropic's stated average for English text
TOKEN_METHOD = (
    f"tokens = ceil(characters / {CHARS_PER_TOKEN:g}), Anthropic's stated average for English "
    "text: the anthropic SDK ships no offline tokenizer and its count_tokens endpoint needs the "
    "network, so this is an estimate, not measured against Claude's tokenizer on these "
    "number-heavy prompts (and tokenizers differ between Claude generations)"
)


def count_tokens(text: str) -> int:
    """The token count of ``text`` by :data:`TOKEN_METHOD`."""
    return math.ceil(len(text) / CHARS_PER_TOKEN)


@contextlib.contextmanager
def teacher_oracle(teacher: TeacherModel) -> Iterator[OracleClient]:
    """A local oracle whose ``claude`` link asks ``teacher``'s model: it drives the sampled
    episodes, builds their prompts and prices them. Its chain is the heuristic alone, so that
    each state is answered on its own observation (a cache answers a near-identical one, of the
    same rounded prompt, with the first one's action)."""
    with (
        local_oracle(chain="heuristic", ORACLE_CLAUDE_MODEL=teacher.model) as url,
        OracleClient(url) as client,
    ):
        yield client


def claude_price(client: OracleClient, model: str) -> LinkPrice:
    """The price of ``model`` as the oracle's ``claude`` link is charged (``GET /backend``); an
    oracle whose claude link asks another model, or has no budget, is an error naming it."""
    price = BackendState.model_validate(client.backend()).links["claude"].price
    where = ", ".join(client.urls)
    if price is None:
        raise ValueError(f"the oracle at {where} prices no claude link (it has no budget)")
    if price.model != model:
        raise ValueError(
            f"the oracle at {where} prices {price.model!r}, not {model!r}: start it with "
            f"ORACLE_CLAUDE_MODEL={model}"
        )
    return price


def sample_observations(
    client: OracleClient,
    env_config: EnvConfig,
    n: int = 200,
    seed: int = 0,
    prompt: str = "full",
) -> list[dict[str, Any]]:
    """``n`` wire-contract ``/recommend`` bodies from the states of seeded episodes (episode
    ``k`` is ``reset(seed=seed + k)``) driven by ``client``'s oracle (:func:`teacher_oracle`
    drives as the heuristic teacher), each body as the trainer sends it: its ``prompt`` variant
    and, after the first step of an episode, the action just taken as ``last_action``."""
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
                action = int(client.recommend(body)["action"])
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
    static: int  # tokens of the cached part: the system text, sent marked cache_control
    dynamic_mean: float  # mean tokens of the per-request part: the user message
    samples: int  # observations measured
    prompt: str  # the prompt variant
    method: str  # how tokens were counted (TOKEN_METHOD)


def measure(
    client: OracleClient, observations: Iterable[dict[str, Any]], prompt: str = "full"
) -> PromptTokens:
    """Tokens of the Claude requests for ``observations`` (bodies, asked in variant ``prompt``),
    from the texts ``client``'s oracle builds (``POST /prompt``): the static (cached) part, the
    same for all of one env and variant, and the mean of the rest."""
    if prompt not in PROMPT_VARIANTS:
        raise ValueError(f"unknown prompt variant {prompt!r}; expected one of {PROMPT_VARIANTS}")
    statics: set[str] = set()
    envs: set[str] = set()
    dynamic: list[int] = []
    for body in observations:
        texts = client.prompt({**body, "prompt": prompt})
        statics.add(texts["system"])
        envs.add(body["env"])
        dynamic.append(count_tokens(texts["user"]))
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

    model: str = ORACLE_CLAUDE_MODEL  # the oracle's default Claude model; priced by prefix
    # [s] per call: about a second to the first token of a Sonnet model on a prompt of a few
    # hundred tokens, plus a few tens of tokens of a short "Final decision" answer; the latency
    # the project's LLM load benchmark assumes too (benchmarks.llm_budget --latency 1.5). An
    # answer that reasons up to max_tokens takes seconds longer.
    latency_s: float = 1.5
    concurrency: int = ORACLE_LLM_CONCURRENCY  # requests in flight at once
    max_tokens: int = ORACLE_LLM_MAX_TOKENS  # output tokens counted per call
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
        limit = fields.pop("concurrency", ORACLE_LLM_CONCURRENCY)
        return cls(concurrency=min(n_envs, limit), **fields)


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
    calls: int, tokens: PromptTokens, price: LinkPrice, teacher: TeacherModel | None = None
) -> Counterfactual:
    """``calls`` teacher calls of ``tokens``' prompts as requests to ``teacher`` (default
    :class:`TeacherModel`), at ``price`` (the oracle's, :func:`claude_price`)."""
    if calls < 0:
        raise ValueError(f"calls must be >= 0, got {calls}")
    teacher = teacher or TeacherModel()
    cached = tokens.static >= teacher.min_cache_tokens
    writes = min(calls, teacher.concurrency) if cached else 0
    cache_read = (calls - writes) * tokens.static if cached else 0
    uncached = calls * (tokens.dynamic_mean + (0 if cached else tokens.static))
    output = calls * teacher.max_tokens
    micro_usd = (  # tokens x USD per million tokens, as the ledger charges them
        round(uncached) * price.input
        + output * price.output
        + writes * tokens.static * price.cache_write
        + cache_read * price.cache_read
    )
    return Counterfactual(
        calls=calls,
        time_s=calls * teacher.latency_s / teacher.concurrency,
        cost_usd=micro_usd / 1e6,
        input_tokens=float(uncached),
        cache_read_tokens=float(cache_read),
        output_tokens=float(output),
        cache_writes=writes,
        cached=cached,
    )


def describe(
    price: LinkPrice, teacher: TeacherModel | None = None, tokens: Iterable[PromptTokens] = ()
) -> str:
    """The paragraph a report prints under its cost table: how the numbers were made, at
    ``price``, and for each of ``tokens`` the prompt sizes measured and whether their static
    part is cached."""
    teacher = teacher or TeacherModel()
    rates = (
        f"input ${price.input:.2f}, cache write ${price.cache_write:.2f}, cache read "
        f"${price.cache_read:.2f}, output ${price.output:.2f}"
    )
    return (
        "Cost and time are counterfactual: offline the teacher is free (the heuristic, "
        "instant; or a fake LLM on loopback, at a latency the study sets), so each teacher "
        "call a run made is priced as the Claude request the oracle's "
        f"claude link would send for it, to {price.model} ({rates} per million tokens, the "
        "oracle's prices: GET /backend). Input tokens are counted on the real prompts of "
        "sampled observations, as the oracle builds them (POST /prompt); "
        f"{TOKEN_METHOD}. The static "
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


__all__ = [
    "ORACLE_CLAUDE_MODEL",
    "ORACLE_LLM_CONCURRENCY",
    "ORACLE_LLM_MAX_TOKENS",
    "TOKEN_METHOD",
    "Counterfactual",
    "PromptTokens",
    "TeacherModel",
    "claude_price",
    "count_tokens",
    "counterfactual",
    "describe",
    "measure",
    "sample_observations",
    "teacher_oracle",
]
