"""Prices of the LLM links, USD per million tokens, by model-name prefix.

The defaults are the providers' list prices for the families named; override or extend them
with ``ORACLE_PRICES``, a JSON object from model name (or prefix) to
``{"input": …, "output": …, "cache_write": …, "cache_read": …}`` (the last two optional). The
longest matching prefix wins. Models of the ``openai`` link default to 0 (a local Ollama); set a
price for hosted ones (Groq, OpenAI) so that ``ORACLE_BUDGET_USD`` means something for them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from oracle_service.budget.protocol import Usage


@dataclass(frozen=True, slots=True)
class Price:
    """USD per million tokens."""

    input: float
    output: float
    cache_write: float | None = None  # defaults to 1.25 x input (Anthropic's 5-minute cache)
    cache_read: float | None = None  # defaults to 0.1 x input

    def cost(self, usage: Usage, discount: float = 1.0) -> float:
        cache_write = self.cache_write if self.cache_write is not None else 1.25 * self.input
        cache_read = self.cache_read if self.cache_read is not None else 0.1 * self.input
        micro = (
            usage.input_tokens * self.input
            + usage.output_tokens * self.output
            + usage.cache_write_tokens * cache_write
            + usage.cache_read_tokens * cache_read
        )
        return micro * discount / 1e6

    def worst_case(self, input_bytes: int, max_tokens: int, discount: float = 1.0) -> float:
        """An upper bound: no token is shorter than one byte, none cheaper to write than this."""
        dearest_input = max(
            self.input, self.cache_write if self.cache_write is not None else 1.25 * self.input
        )
        return (input_bytes * dearest_input + max_tokens * self.output) * discount / 1e6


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
