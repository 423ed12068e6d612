"""pytest fixtures that yield a running fake LLM server, fresh for each test.

Use them from a test module, or re-export them in ``tests/conftest.py`` so every test sees them::

    from tests.fakes.fixtures import fake_anthropic, fake_openai  # noqa: F401

    def test_backend(fake_anthropic):
        fake_anthropic.answer = "Clear road.\\nFinal decision: FASTER"
        fake_anthropic.faults = ["429", "ok"]
        client = anthropic.AsyncAnthropic(api_key="test", base_url=fake_anthropic.url)
        ...

Everything a test may want to change (``answer``, ``latency``, ``faults``, ``hang``, ...) is an
attribute of the running fake, so these fixtures take no parameters.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from fakes import FakeAnthropic, FakeOpenAI


@pytest.fixture
def fake_anthropic() -> Iterator[FakeAnthropic]:
    """A :class:`FakeAnthropic` on a free loopback port; pass ``base_url=fake_anthropic.url``."""
    with FakeAnthropic() as fake:
        yield fake


@pytest.fixture
def fake_openai() -> Iterator[FakeOpenAI]:
    """A :class:`FakeOpenAI` on a free loopback port; pass ``base_url=fake_openai.base_url``."""
    with FakeOpenAI() as fake:
        yield fake
