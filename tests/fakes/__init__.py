"""Wire-level fake LLM servers for tests: the official SDKs talk to them over loopback HTTP.

* :class:`FakeAnthropic` — Messages and Message Batches API (``base_url=fake.url``).
* :class:`FakeOpenAI` — OpenAI-compatible chat completions (``base_url=fake.base_url``).

Both are context managers; :mod:`tests.fakes.fixtures` has ``fake_anthropic`` / ``fake_openai``
pytest fixtures. See each module's docstring for the simulated behaviour and fault kinds.
"""

from tests.fakes._common import DEFAULT_ANSWER, FAULT_KINDS, GARBAGE_ANSWER, count_tokens
from tests.fakes.anthropic_server import FakeAnthropic
from tests.fakes.openai_server import FakeOpenAI

__all__ = [
    "DEFAULT_ANSWER",
    "FAULT_KINDS",
    "GARBAGE_ANSWER",
    "FakeAnthropic",
    "FakeOpenAI",
    "count_tokens",
]
