"""A teacher's answers on a set of states, through the oracle's own ``openai`` link in-process.

For every state the prompt is the oracle's (:func:`oracle_service.domain.prompts.build_prompt`
of the variant asked), sent by :class:`~oracle_service.links.openai_compat.OpenAICompatLink`
itself with ``ORACLE_LLM_STRUCTURED``'s ``mode`` (``off``: free text; ``json_object``: the
action enum as llama-cpp-python's server takes it), so that what is counted is what the oracle
would get: the link's parse (the structured answer, else the ``Final decision:`` line), its one
reminder turn after an unparsable answer, its timeout and retries. Each request is timed on its
own (:class:`TimedLink`): the latency of a call is one request's, a reminder turn is a second
call.

Every answer is one record item (:mod:`benchmarks._record`), with the seconds of each
request, the server's CPU seconds (``server_cpu_s``, when the server is a process started here)
and ``how`` it was read: ``structured`` (the JSON answer), ``decision`` (the ``Final decision:``
line of the first answer), ``reminder`` (parsed after the reminder turn), ``unparsable`` (neither
turn), or ``error:<reason>`` (the link passed for another reason: a timeout, a refused request).

The heuristic is the in-process rule-based driver (:func:`heuristic_action`), timed the same
way per call (its "latency" is its decision's CPU time, microseconds: no network).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from benchmarks._record import Record
from benchmarks.prompt_teacher.diagnose import heuristic_action
from oracle_service.budget.pricing import FREE
from oracle_service.contract.schemas import Observation
from oracle_service.domain.parsing import parse_structured_action
from oracle_service.errors import UnparsableAnswer
from oracle_service.links.base import Answer, Query
from oracle_service.links.llm import Completion, LLMOptions
from oracle_service.links.openai_compat import OpenAICompatLink
from oracle_service.links.structured import STRUCTURED_MODES, StructuredMode

log = logging.getLogger(__name__)

Body = dict[str, Any]
#: The identifying fields of an answer in a record file.
FIELDS = ("states", "teacher", "mode", "variant", "index")
HEURISTIC = "heuristic"


@dataclass(frozen=True)
class Endpoint:
    """An OpenAI-compatible server a teacher answers from: the local model's, or a fake's."""

    name: str  # the teacher's name in the results: "local", "careful", "assertive"
    base_url: str  # e.g. http://127.0.0.1:8080/v1
    model: str  # the model name sent (a llama-cpp-python server serves any name)
    api_key: str = "not-needed"
    #: The server process's CPU seconds so far, when it is a process of ours (the local model
    #: started here): each answer then records the CPU it cost the server, a figure a busy
    #: machine does not inflate as it does the wall time.
    cpu_seconds: Callable[[], float] | None = field(default=None, compare=False)


class TimedLink(OpenAICompatLink):
    """The oracle's ``openai`` link, each request's seconds and text kept in :attr:`calls`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.calls: list[tuple[float, str]] = []

    async def request(self, system: str, messages: list[dict[str, str]]) -> Completion:
        start = time.perf_counter()
        try:
            completion = await super().request(system, messages)
        except Exception:
            self.calls.append((time.perf_counter() - start, ""))
            raise
        self.calls.append((time.perf_counter() - start, completion.text))
        return completion


def link_for(endpoint: Endpoint, mode: StructuredMode, options: LLMOptions) -> TimedLink:
    if mode not in STRUCTURED_MODES:
        raise ValueError(f"unknown structured-answer mode {mode!r}; expected {STRUCTURED_MODES}")
    return TimedLink(
        structured=mode,
        model_name=endpoint.model,
        price=FREE,
        ledger=None,  # no budget: every call goes out
        limiter=asyncio.Semaphore(1),  # one call at a time, as a local server serves them
        options=options,
        api_key=endpoint.api_key,
        base_url=endpoint.base_url,
    )


def how_read(result: Answer | Any, calls: Sequence[tuple[float, str]], mode: str) -> str:
    """``structured``, ``decision``, ``reminder``, ``unparsable`` or ``error:<reason>``."""
    if not isinstance(result, Answer):
        reason = getattr(result, "reason", "error")
        return "unparsable" if reason == "unparsable" else f"error:{reason}"
    if len(calls) > 1:
        return "reminder"
    if mode != "off":
        try:
            parse_structured_action(calls[-1][1])
            return "structured"
        except UnparsableAnswer:
            pass
    return "decision"


async def _ask(link: TimedLink, body: Body, variant: str) -> tuple[str | None, str, list[float]]:
    observation = Observation.model_validate({**body, "prompt": variant})
    link.calls = []
    result = await link.answer(Query.of(observation, link.model))
    how = how_read(result, link.calls, link.structured)
    action = result.action.name if isinstance(result, Answer) else None
    return action, how, [round(s, 4) for s, _ in link.calls]


@dataclass(frozen=True)
class Job:
    """One teacher's answers on one set of states."""

    states: str  # the set's name
    bodies: Sequence[Body]
    teacher: str  # an Endpoint's name, or "heuristic"
    mode: str  # ORACLE_LLM_STRUCTURED; "-" for the heuristic
    variant: str = "full"

    def identity(self, index: int) -> tuple[Any, ...]:
        return (self.states, self.teacher, self.mode, self.variant, index)


def _todo(job: Job, record: Record, indices: Sequence[int] | None) -> list[int]:
    wanted = range(len(job.bodies)) if indices is None else indices
    bad = [i for i in wanted if not 0 <= i < len(job.bodies)]
    if bad:
        raise ValueError(f"states {bad[:5]} are not in set {job.states!r} of {len(job.bodies)}")
    return [i for i in wanted if job.identity(i) not in record]


def _item(job: Job, i: int, action: str | None, how: str, seconds: list[float]) -> dict[str, Any]:
    return {
        "states": job.states, "teacher": job.teacher, "mode": job.mode, "variant": job.variant,
        "index": i, "action": action, "how": how, "seconds": seconds,
    }  # fmt: skip


Progress = Callable[[str], None]


def run_heuristic(job: Job, record: Record, progress: Progress) -> int:
    """The heuristic's action on every state of ``job`` not in ``record``; returns how many."""
    todo = _todo(job, record, None)
    for i in todo:
        start = time.perf_counter()
        action = heuristic_action(dict(job.bodies[i]))
        record.add(_item(job, i, action, "rules", [round(time.perf_counter() - start, 6)]))
    if todo:
        progress(f"{job.states}: heuristic on {len(todo)} states")
    return len(todo)


def run_endpoint(
    job: Job,
    endpoint: Endpoint,
    record: Record,
    progress: Progress,
    *,
    options: LLMOptions,
    indices: Sequence[int] | None = None,
    deadline: float = float("inf"),
    every: int = 25,
) -> int:
    """``endpoint``'s answer on every state of ``job`` (those of ``indices``, default all) not
    in ``record``, each appended as it comes, until ``deadline`` (``time.monotonic()``);
    returns how many."""
    todo = _todo(job, record, indices)
    if not todo:
        return 0

    async def answer_all() -> int:
        link = link_for(endpoint, job.mode, options)  # type: ignore[arg-type]
        done = 0
        try:
            for i in todo:
                if time.monotonic() > deadline:
                    break
                cpu = endpoint.cpu_seconds() if endpoint.cpu_seconds else None
                action, how, seconds = await _ask(link, job.bodies[i], job.variant)
                item = _item(job, i, action, how, seconds)
                if endpoint.cpu_seconds is not None and cpu is not None:
                    item["server_cpu_s"] = round(endpoint.cpu_seconds() - cpu, 3)
                record.add(item)
                done += 1
                if done % every == 0 or done == len(todo):
                    progress(f"{job.states}: {endpoint.name} {job.mode} {job.variant}: "
                             f"{done}/{len(todo)} ({how}, {sum(seconds):.2f} s)")  # fmt: skip
        finally:
            await link.aclose()
        return done

    return asyncio.run(answer_all())


def answers(record: Record, job: Job) -> Iterator[dict[str, Any]]:
    """The recorded items of ``job``, in state order."""
    items = record.select(states=job.states, teacher=job.teacher, mode=job.mode,
                          variant=job.variant)  # fmt: skip
    yield from sorted(items, key=lambda item: item["index"])
