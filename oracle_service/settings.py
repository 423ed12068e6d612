"""Service settings, read from the environment (see README "Settings").

One pydantic-settings class, every field read from ``ORACLE_<FIELD NAME>`` (the SDKs' own
``ANTHROPIC_*`` and ``OPENAI_*`` keep their names). :func:`get_settings` reads the environment
once; ``create_app(settings)`` takes one directly, and routes reach it through
``oracle_service.http.deps``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AliasChoices, Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from oracle_service.contract.schemas import LINK_NAMES
from oracle_service.links.structured import StructuredMode

DEFAULT_CLAUDE_MODEL = "claude-sonnet-5-5"  # the current Sonnet (the thesis used Sonnet)
DEFAULT_OPENAI_MODEL = "phi3"


class Settings(BaseSettings):
    """Everything the service reads from its environment: field ``x`` is ``ORACLE_X``, but for
    the four variables the Anthropic and OpenAI SDKs define (``ANTHROPIC_API_KEY``, ...).
    Fields may also be given by name (``Settings(chain="heuristic", cache_dir=...)``)."""

    model_config = SettingsConfigDict(env_prefix="ORACLE_", extra="ignore", populate_by_name=True)

    chain: Annotated[list[str] | None, NoDecode] = Field(
        default=None,
        description="the answer chain, a comma list of the links cache, surrogate, claude, openai "
        "and heuristic, asked in that order until one answers",
        json_schema_extra={
            "shown_default": "cache,heuristic; cache,surrogate,claude,heuristic when "
            "ANTHROPIC_API_KEY is set"
        },
    )
    cache_dir: Path = Field(
        default=Path(".oracle-cache"),
        description="the answer cache (diskcache), the budget ledger, the label jobs and the "
        "distillation log; processes sharing it share answers. Unusable: logged, and the service "
        "runs without what needs it",
    )
    store: str | None = Field(
        default=None,
        description="redis://host:6379/0 (or rediss://, unix://): the store shared by oracle "
        "replicas (answer cache, budget, single-flight, label jobs, teacher queue, chain); unset: "
        "the files in ORACLE_CACHE_DIR",
    )
    store_heartbeat_s: float = Field(
        default=10.0,
        ge=1.0,
        le=3600.0,
        description="[s] with a store: a replica not heard from this long counts as dead (its "
        "budget reservations become uncertain spend)",
    )
    surrogate_path: Path | None = Field(
        default=None,
        description="the surrogate model file loaded at start (python -m surrogate.fit --out); "
        "PUT /backend with surrogate_path replaces it at run time",
    )
    surrogate_max_unpacked_mb: float = Field(
        default=512.0,
        gt=0.0,
        le=1e6,
        description="[MB] a surrogate model archive that would unpack to more (the sizes its zip "
        "directory declares) is refused (422, or the link unavailable at start) before any of it "
        "is read; the project's models unpack to under 1 MB",
    )
    surrogate_min_confidence: float = Field(
        default=0.9,
        ge=0.0,
        le=1.0,
        description="[probability] the surrogate answers only at or above this class "
        "probability (its fit report recommends one); PUT /backend changes it",
    )
    claude_model: str = Field(
        default=DEFAULT_CLAUDE_MODEL,
        description="the Claude model of the claude link (the thesis used Sonnet)",
    )
    openai_model: str = Field(
        default=DEFAULT_OPENAI_MODEL,
        description="the model of the OpenAI-compatible endpoint of the openai link",
    )
    openai_base_url: str | None = Field(
        default=None,
        validation_alias=AliasChoices("OPENAI_BASE_URL", "openai_base_url"),
        description="the OpenAI-compatible chat-completions endpoint (Groq, Ollama, vLLM, ...); "
        "the openai link is unavailable without it",
    )
    openai_api_key: SecretStr | None = Field(
        default=None,
        validation_alias=AliasChoices("OPENAI_API_KEY", "openai_api_key"),
        description="the key of the OpenAI-compatible endpoint, as the OpenAI SDK reads it",
    )
    anthropic_api_key: SecretStr | None = Field(
        default=None,
        validation_alias=AliasChoices("ANTHROPIC_API_KEY", "anthropic_api_key"),
        description="the Anthropic key, as the Anthropic SDK reads it; set, the claude link can "
        "answer and the default chain becomes cache,surrogate,claude,heuristic",
    )
    anthropic_base_url: str | None = Field(
        default=None,
        validation_alias=AliasChoices("ANTHROPIC_BASE_URL", "anthropic_base_url"),
        description="another Anthropic API endpoint (a proxy, the fake of fakes/), as the "
        "Anthropic SDK reads it",
    )
    budget_usd: float | None = Field(
        default=None,
        ge=0.0,
        le=1e12,
        description="[USD] the shared LLM budget's money limit; a change of it at restart "
        "replaces the stored limit, a PUT /budget change survives restarts otherwise",
        json_schema_extra={"shown_default": "unlimited"},
    )
    budget_calls: int | None = Field(
        default=None,
        ge=0,
        le=10**15,
        description="[calls] the shared LLM budget's call limit; restarts and PUT /budget as "
        "ORACLE_BUDGET_USD",
        json_schema_extra={"shown_default": "unlimited"},
    )
    llm_concurrency: int = Field(
        default=8,
        ge=1,
        le=1024,
        description="[calls] LLM calls in flight at most, both LLM links together",
    )
    llm_timeout: float = Field(
        default=30.0,
        gt=0.0,
        description="[s] per LLM request attempt",
    )
    llm_retries: int = Field(
        default=3,
        ge=0,
        le=10,
        description="[requests] retries of a failed LLM request (429/529/5xx/timeout), with a "
        "backoff that honours retry-after",
    )
    llm_max_tokens: int = Field(
        default=300,
        ge=16,
        le=8192,
        description="[tokens] output tokens per LLM answer (reasoning, then the decision)",
    )
    llm_structured: StructuredMode = Field(
        default="off",
        description='the openai link asks for a structured answer, {"action": <one of the '
        "five action names>}: json_schema (response_format json_schema: OpenAI, vLLM, "
        "llama.cpp's llama-server), json_object (response_format json_object with the schema: "
        "llama-cpp-python's server), grammar (a GBNF grammar in the request's grammar field: "
        "llama.cpp); off: a free answer. The prompt is unchanged and its Final decision line is "
        "the fallback. The mode enters the cache key: the answers are recorded as model "
        "openai:<model>+<mode>, since an answer held to the five names, without the reasoning "
        "the prompt asks for, is not the free answer, and a restart in another mode over the "
        "same cache must not serve the other mode's answers as its own",
    )
    prices: dict[str, dict[str, float]] = Field(
        default_factory=dict,
        description='JSON: model (prefix) -> {"input", "output", "cache_write"?, "cache_read"?} '
        "in USD per million tokens, over the built-in table of oracle_service.budget.pricing; "
        "openai models default to 0",
        json_schema_extra={"shown_default": "the built-in table"},
    )
    label_concurrency: int = Field(
        default=8,
        ge=1,
        le=256,
        description="[items] a /label job has this many answered at once",
    )
    job_lease_s: float = Field(
        default=10.0,
        gt=0.0,
        le=3600.0,
        description="[s] with ORACLE_STORE: the lease under which one replica runs a /label job "
        "(renewed every third of it); a killed replica's jobs are taken over once it expires",
    )
    flight_lock_s: float = Field(
        default=10.0,
        ge=0.3,
        le=3600.0,
        description="[s] with ORACLE_STORE: how long a single-flight lock lives unless its owner "
        "renews it (every third of it, while the LLM call lasts); a prompt whose replica died "
        "is asked by another at most this long later",
    )
    batch_poll_seconds: float = Field(
        default=30.0,
        gt=0.0,
        description="[s] between polls of a Message Batch of a /label job in batch mode",
    )
    chain_mode: Literal["sync", "async"] = Field(
        default="sync",
        description="async: a request that reaches an LLM link is answered at once by a stand-in "
        "(surrogate guess or heuristic, flagged deferred) and queued for the LLM in the background",
    )
    async_queue_size: int = Field(
        default=10_000,
        ge=1,
        le=10_000_000,
        description="[observations] the asynchronous teacher's queue holds this many at most "
        "(the most uncertain kept)",
    )
    async_calls_per_window: int | None = Field(
        default=None,
        ge=1,
        le=10**9,
        description="[calls] at most this many background LLM asks start per async_window_s "
        "(unset: only the concurrency limit paces them)",
    )
    async_window_s: float = Field(
        default=60.0,
        gt=0.0,
        le=86400.0,
        description="[s] the pacing window of async_calls_per_window",
    )
    api_key: SecretStr | None = Field(
        default=None,
        description="when set, every route but /health and /dashboard (the page and its files, "
        "which hold no figure) needs the header X-API-Key equal to it",
    )
    admin_key: SecretStr | None = Field(
        default=None,
        description="the PUT routes (/backend, /budget) need the header X-Admin-Key equal to it; "
        "unset, they are refused (403)",
    )
    max_body_bytes: int = Field(
        default=4 * 1024 * 1024,
        ge=1024,
        description="[bytes] larger request bodies get 413 before they are read",
    )
    memory_cache_entries: int = Field(
        default=65536,
        ge=0,
        description="[answers] held in process memory in front of the disk cache or the store "
        "(0: none)",
    )
    header_timeout: float = Field(
        default=10.0,
        gt=0.0,
        le=3600.0,
        description="[s] a request head (request line and headers) not complete this long after "
        "the connection opened or the request began closes the connection",
    )
    body_timeout: float = Field(
        default=30.0,
        gt=0.0,
        le=3600.0,
        description="[s] a request body not complete this long after its head is answered 408 "
        "and its connection closed (4 MiB in 30 s is 140 KB/s)",
    )
    max_header_bytes: int = Field(
        default=64 * 1024,
        ge=1024,
        le=16 * 1024 * 1024,
        description="[bytes] a request head (request line and headers) over this is answered 431 "
        "and its connection closed, before any key check; no more of it is read",
    )
    max_connections: int = Field(
        default=1024,
        ge=1,
        le=1_000_000,
        description="[connections] open client connections at most: one more closes the one "
        "waiting longest on its client (idle, or sending its head or body), or is answered 503 "
        "when every connection has a request in progress; lowered at start to fit RLIMIT_NOFILE",
    )
    log_level: str = Field(
        default="info",
        description="the logging level: debug, info, warning, error (python -m oracle_service "
        "--log-level sets it too)",
    )
    telemetry: bool = Field(
        default=False,
        description="[on/off] FastAPI's own OpenTelemetry instrumentation (spans, metrics and "
        "logs to the process's global OpenTelemetry providers, which FastAPI turns on by "
        "default); off by default: its check on every request costs about 8-12 us of CPU, and "
        "the oracle's figures are GET /metrics and GET /stats",
    )
    tensorboard_url: str | None = Field(
        default="http://localhost:6006/",
        description="the TensorBoard of the trainers' curves (`tensorboard --logdir runs`), as "
        "the browser opens it: GET /dashboard links to it; empty: no link",
    )
    history_every_s: float = Field(
        default=10.0,
        ge=0.05,
        le=3600.0,
        description="[s] between two samples of the counters that GET /stats/history keeps for "
        "the dashboard's charts (the last 360: an hour at the default)",
    )

    @field_validator("chain", mode="before")
    @classmethod
    def _split_chain(cls, value: Any) -> Any:
        if isinstance(value, str):
            value = [part.strip() for part in value.split(",") if part.strip()]
        if value is not None:
            unknown = [name for name in value if name not in LINK_NAMES]
            if unknown:
                raise ValueError(
                    f"ORACLE_CHAIN names unknown link(s) {unknown}; known: {', '.join(LINK_NAMES)}"
                )
            if not value:
                raise ValueError("ORACLE_CHAIN is empty; name at least one link")
            if len(set(value)) != len(value):
                raise ValueError(f"ORACLE_CHAIN names a link twice: {value}")
        return value

    @field_validator("store")
    @classmethod
    def _check_store(cls, value: str | None) -> str | None:
        if value is None or not value.strip():
            return None
        value = value.strip()
        if not value.startswith(("redis://", "rediss://", "unix://")):
            raise ValueError(
                f"ORACLE_STORE must be a Redis URL (redis://host:6379/0, rediss://..., "
                f"unix:///path/redis.sock), not {value!r}; leave it unset for the files in "
                "ORACLE_CACHE_DIR"
            )
        return value

    @field_validator("tensorboard_url")
    @classmethod
    def _check_tensorboard_url(cls, value: str | None) -> str | None:
        if value is None or not value.strip():
            return None
        value = value.strip()
        if not value.startswith(("http://", "https://")):
            raise ValueError(
                f"ORACLE_TENSORBOARD_URL must be an http:// or https:// URL, not {value!r}; "
                "leave it empty for no link"
            )
        return value

    @field_validator("prices")
    @classmethod
    def _check_prices(cls, value: dict[str, Any]) -> dict[str, Any]:
        from oracle_service.budget.pricing import parse_prices

        parse_prices(value)
        return value

    @property
    def initial_chain(self) -> list[str]:
        if self.chain is not None:
            return list(self.chain)
        if self.anthropic_api_key is not None:
            return ["cache", "surrogate", "claude", "heuristic"]
        return ["cache", "heuristic"]


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings, read once from the environment."""
    return Settings()
