"""The fake Claude as the tests configure the oracle to ask it: the model name and answer they
share, the settings that point an oracle at a :class:`fakes.FakeAnthropic` (an in-process
app's fields, or a process's environment), the app in-process with the LLM tests' defaults, and
what the fake's tokens cost."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import httpx
from fastapi import FastAPI

from fakes import FakeAnthropic
from oracle_service.budget import Usage
from oracle_service.budget.pricing import price_for
from tests.helpers.app import async_app

__all__ = ["ADMIN", "DECIDE", "MODEL", "claude_env", "claude_settings", "fake_cost", "llm_app"]

MODEL = "claude-sonnet-5-5"
ADMIN = {"X-Admin-Key": "adm"}  # the admin key of :func:`llm_app`
DECIDE = "The lead vehicle is slower and close.\nFinal decision: SLOWER"


def claude_settings(fake: FakeAnthropic, **more: Any) -> dict[str, Any]:
    """``Settings`` fields of an app in-process whose chain ``cache,claude,heuristic`` asks
    ``fake``; ``more`` adds or replaces fields."""
    return {
        "chain": "cache,claude,heuristic",
        "anthropic_api_key": "sk-test",
        "anthropic_base_url": fake.url,
        **more,
    }


def claude_env(fake: FakeAnthropic, **more: str) -> dict[str, str]:
    """The environment of an oracle process whose chain ``cache,claude,heuristic`` asks ``fake``
    as :data:`MODEL`; ``more`` adds or replaces settings (``ORACLE_STORE=...``)."""
    return {
        "ORACLE_CHAIN": "cache,claude,heuristic",
        "ANTHROPIC_API_KEY": "sk-test",
        "ANTHROPIC_BASE_URL": fake.url,
        "ORACLE_CLAUDE_MODEL": MODEL,
        **more,
    }


def llm_app(
    folder: Path, **settings: Any
) -> contextlib.AbstractAsyncContextManager[tuple[httpx.AsyncClient, FastAPI]]:
    """:func:`tests.helpers.app.async_app` with the LLM tests' defaults: the admin key ``adm``,
    :data:`MODEL`, two retries (``llm_app(tmp_path, **claude_settings(fake))``)."""
    settings.setdefault("admin_key", "adm")
    settings.setdefault("claude_model", MODEL)
    settings.setdefault("llm_retries", 2)
    return async_app(folder, **settings)


def fake_cost(fake: FakeAnthropic, discount: float = 1.0) -> float:
    """The fake's own token totals, priced as the ledger prices them (``discount`` 0.5: the
    Message Batches API)."""
    u = fake.usage
    usage = Usage(
        u["input_tokens"],
        u["output_tokens"],
        u["cache_creation_input_tokens"],
        u["cache_read_input_tokens"],
    )
    return price_for(MODEL).cost(usage, discount)
