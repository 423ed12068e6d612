"""The fake Anthropic API: Messages (:mod:`.messages`) and Message Batches (:mod:`.batches`),
requests read by :mod:`.request`, served together by :class:`FakeAnthropic` (:mod:`.server`)."""

from fakes.anthropic.request import InvalidRequest, parse_prompt
from fakes.anthropic.server import FakeAnthropic

__all__ = ["FakeAnthropic", "InvalidRequest", "parse_prompt"]
