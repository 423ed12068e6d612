"""Prices of the LLM links, USD per million tokens, by model-name prefix.

The defaults are the providers' list prices for the families named; override or extend them
with ``ORACLE_PRICES``, a JSON object from model name (or prefix) to
``{"input": …, "output": …, "cache_write": …, "cache_read": …}`` (the last two optional). The
longest matching prefix wins. Models of the ``openai`` link default to 0 (a local Ollama); set a
price for hosted ones (Groq, OpenAI) so that ``ORACLE_BUDGET_USD`` means something for them.
"""

from __future__ import annotations

from typing import Any

from oracle_service.budget import Price

DEFAULT_PRICES: dict[str, Price] = {
    "claude-sonnet": Price(input=3.0, output=15.0, cache_write=3.75, cache_read=0.30),
    "claude-3-5-sonnet": Price(input=3.0, output=15.0, cache_write=3.75, cache_read=0.30),
    "claude-3-7-sonnet": Price(input=3.0, output=15.0, cache_write=3.75, cache_read=0.30),
    "claude-haiku": Price(input=1.0, output=5.0, cache_write=1.25, cache_read=0.10),
    "claude-opus-4-5": Price(input=5.0, output=25.0, cache_write=6.25, cache_read=0.50),
    "claude-opus": Price(input=15.0, output=75.0, cache_write=18.75, cache_read=1.50),
    "claude": Price(input=3.0, output=15.0, cache_write=3.75, cache_read=0.30),
}
FREE = Price(input=0.0, output=0.0, cache_write=0.0, cache_read=0.0)


def parse_prices(raw: dict[str, Any]) -> dict[str, Price]:
    prices = {}
    for model, entry in raw.items():
        if not isinstance(entry, dict) or not {"input", "output"} <= set(entry):
            raise ValueError(
                f"ORACLE_PRICES[{model!r}] must be an object with 'input' and 'output' "
                f"(USD per million tokens), got {entry!r}"
            )
        unknown = set(entry) - {"input", "output", "cache_write", "cache_read"}
        if unknown:
            raise ValueError(f"ORACLE_PRICES[{model!r}] has unknown keys {sorted(unknown)}")
        values = {k: float(v) for k, v in entry.items()}
        if any(v < 0 for v in values.values()):
            raise ValueError(f"ORACLE_PRICES[{model!r}] has a negative price")
        prices[model] = Price(**values)
    return prices


def price_for(
    model: str, overrides: dict[str, Price] | None = None, default: Price = FREE
) -> Price:
    table = {**DEFAULT_PRICES, **(overrides or {})}
    matches = [prefix for prefix in table if model.startswith(prefix)]
    return table[max(matches, key=len)] if matches else default
