"""Every variable the settings reference documents (docs/reference/settings.md, generated from
``Settings`` by docs_gen.settings) is read by ``Settings`` as documented, and this test knows a
valid value for each: a field added without one fails here."""

from __future__ import annotations

import json
from typing import Any

import pytest

from docs_gen import settings as reference
from oracle_service.settings import Settings

#: A valid value for every documented variable, and the field it sets.
VALUES: dict[str, tuple[str, str]] = {
    "ORACLE_CHAIN": ("heuristic", "chain"),
    "ORACLE_CACHE_DIR": ("/tmp/elsewhere", "cache_dir"),
    "ORACLE_MEMORY_CACHE_ENTRIES": ("12", "memory_cache_entries"),
    "ORACLE_STORE": ("redis://127.0.0.1:6380/2", "store"),
    "ORACLE_STORE_HEARTBEAT_S": ("4.5", "store_heartbeat_s"),
    "ORACLE_SURROGATE_PATH": ("/models/s.joblib", "surrogate_path"),
    "ORACLE_SURROGATE_MIN_CONFIDENCE": ("0.75", "surrogate_min_confidence"),
    "ORACLE_SURROGATE_MAX_UNPACKED_MB": ("64", "surrogate_max_unpacked_mb"),
    "ORACLE_CLAUDE_MODEL": ("claude-x", "claude_model"),
    "ORACLE_OPENAI_MODEL": ("llama", "openai_model"),
    "OPENAI_BASE_URL": ("http://127.0.0.1:1/v1", "openai_base_url"),
    "OPENAI_API_KEY": ("sk-openai", "openai_api_key"),
    "ANTHROPIC_API_KEY": ("sk-ant", "anthropic_api_key"),
    "ANTHROPIC_BASE_URL": ("http://127.0.0.1:2", "anthropic_base_url"),
    "ORACLE_BUDGET_USD": ("2.5", "budget_usd"),
    "ORACLE_BUDGET_CALLS": ("7", "budget_calls"),
    "ORACLE_PRICES": ('{"claude": {"input": 1.5, "output": 2.5}}', "prices"),
    "ORACLE_LLM_CONCURRENCY": ("3", "llm_concurrency"),
    "ORACLE_CHAIN_MODE": ("async", "chain_mode"),
    "ORACLE_ASYNC_QUEUE_SIZE": ("50", "async_queue_size"),
    "ORACLE_ASYNC_CALLS_PER_WINDOW": ("12", "async_calls_per_window"),
    "ORACLE_ASYNC_WINDOW_S": ("30", "async_window_s"),
    "ORACLE_LLM_TIMEOUT": ("4.5", "llm_timeout"),
    "ORACLE_LLM_RETRIES": ("1", "llm_retries"),
    "ORACLE_LLM_MAX_TOKENS": ("64", "llm_max_tokens"),
    "ORACLE_LLM_STRUCTURED": ("json_object", "llm_structured"),
    "ORACLE_LABEL_CONCURRENCY": ("2", "label_concurrency"),
    "ORACLE_JOB_LEASE_S": ("2.5", "job_lease_s"),
    "ORACLE_FLIGHT_LOCK_S": ("3", "flight_lock_s"),
    "ORACLE_BATCH_POLL_SECONDS": ("0.5", "batch_poll_seconds"),
    "ORACLE_API_KEY": ("k", "api_key"),
    "ORACLE_ADMIN_KEY": ("a", "admin_key"),
    "ORACLE_MAX_BODY_BYTES": ("2048", "max_body_bytes"),
    "ORACLE_HEADER_TIMEOUT": ("2.5", "header_timeout"),
    "ORACLE_BODY_TIMEOUT": ("4.5", "body_timeout"),
    "ORACLE_MAX_HEADER_BYTES": ("8192", "max_header_bytes"),
    "ORACLE_MAX_CONNECTIONS": ("20", "max_connections"),
    "ORACLE_LOG_LEVEL": ("debug", "log_level"),
    "ORACLE_TENSORBOARD_URL": ("https://tb.example:6006/", "tensorboard_url"),
    "ORACLE_HISTORY_EVERY_S": ("2.5", "history_every_s"),
    "ORACLE_TELEMETRY": ("True", "telemetry"),
}


def documented() -> set[str]:
    return reference.documented(reference.page())


def test_the_table_and_this_test_name_the_same_variables():
    assert documented() == set(VALUES)


@pytest.mark.parametrize("name", sorted(VALUES))
def test_each_documented_variable_is_read(monkeypatch, name):
    value, field = VALUES[name]
    for other in VALUES:
        monkeypatch.delenv(other, raising=False)
    default = getattr(Settings(), field)
    monkeypatch.setenv(name, value)
    read = getattr(Settings(), field)
    assert read != default, name
    assert as_text(read) == as_text(parse(value, read)), name


def parse(value: str, like: Any) -> Any:
    """``value`` as the type of ``like``, the way a reader of the reference would take it."""
    if isinstance(like, dict):
        return json.loads(value)
    if isinstance(like, float):
        return float(value)
    return value


def as_text(value: Any) -> str:
    if hasattr(value, "get_secret_value"):
        return str(value.get_secret_value())
    if isinstance(value, list):
        return ",".join(value)
    if isinstance(value, dict):
        return json.dumps(value, sort_keys=True)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def test_fields_can_be_given_by_name(tmp_path):
    settings = Settings(chain="cache,heuristic", cache_dir=tmp_path, anthropic_api_key="sk")
    assert settings.initial_chain == ["cache", "heuristic"] and settings.cache_dir == tmp_path
    assert settings.anthropic_api_key is not None


@pytest.mark.parametrize("value", ["localhost:6379", "http://127.0.0.1:6379", "postgres://x/0"])
def test_a_store_that_is_not_a_redis_url_is_refused_naming_the_variable(value):
    with pytest.raises(ValueError, match="ORACLE_STORE must be a Redis URL"):
        Settings(store=value)


def test_every_field_says_what_it_is():
    """The settings reference is generated from these descriptions: none may be missing."""
    missing = [name for name, f in Settings.model_fields.items() if not f.description]
    assert not missing, f"Settings fields without a description: {missing}"
