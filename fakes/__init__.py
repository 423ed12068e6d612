"""Product testing tools: wire-level fake LLM servers that the official SDKs talk to over loopback.

The tests and the benchmarks run the service's LLM links against these instead of a paid
provider; they speak the real wire protocol (request checks, response shapes, error bodies,
retry headers), so the SDKs' own retry, timeout and parsing code runs unpatched. They are not
part of the service: the service never imports them and its image does not ship them.

* :class:`FakeAnthropic` — Messages and Message Batches API (``base_url=fake.url``).
* :class:`FakeOpenAI` — OpenAI-compatible chat completions (``base_url=fake.base_url``).

Both are context managers; :mod:`tests.fakes.fixtures` has ``fake_anthropic`` / ``fake_openai``
pytest fixtures. The layout, one concept a module:

* :mod:`fakes.server` — what every fake shares: answers, faults, latency, counters;
* :mod:`fakes.loopback` — serving the app on a free loopback port from a thread;
* :mod:`fakes.faults` — fault kinds, the schedule-then-coin :class:`~fakes.faults.FaultPlan`;
* :mod:`fakes.answers` — default answers and the deterministic token count;
* :mod:`fakes.anthropic` — the Anthropic wire protocol (request, messages, batches, server);
* :mod:`fakes.openai` — the OpenAI-compatible wire protocol;
* :mod:`fakes.teacher` — an answer function that decides from the prompt text alone
  (``FakeAnthropic(answer=PromptTeacher("assertive"))``).

Beside them, not fakes: :mod:`fakes.servers` starts the real ``redis-server`` and nginx (the
repository's balancer config) on loopback, for the tests and the replica benchmark alike.
"""

from fakes.answers import DEFAULT_ANSWER, GARBAGE_ANSWER, count_tokens
from fakes.anthropic import FakeAnthropic
from fakes.faults import FAULT_KINDS
from fakes.openai import FakeOpenAI

__all__ = [
    "DEFAULT_ANSWER",
    "FAULT_KINDS",
    "GARBAGE_ANSWER",
    "FakeAnthropic",
    "FakeOpenAI",
    "count_tokens",
]
