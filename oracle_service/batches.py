"""``/label`` jobs in ``"mode": "batch"``: one Anthropic Message Batch per job.

1. Items whose prompt the cache already holds (under the Claude model's key) are done at once.
2. The remaining *distinct* prompts go out as one batch (``custom_id`` = the prompt id's hex),
   after reserving their worst case at the batch discount (50%). The batch id is stored with the
   job before anything else happens, so a restart polls that batch rather than paying again.
3. The job polls until the batch has ended, then reads the results: every answer is parsed,
   written to the cache and the distillation log, and marks each item that asked that prompt;
   errored, expired or unparsable results mark their items failed.
4. The ledger is settled with the real usage, priced at the discount.
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING, Any

from oracle_service.backends.base import Answer, Query
from oracle_service.backends.claude import ClaudeLink, completion_of
from oracle_service.budget import Usage
from oracle_service.errors import ConfigError, UnparsableAnswer
from oracle_service.parsing import extract_rationale, parse_action
from oracle_service.prompts import build_prompt, prompt_id
from oracle_service.scene import analyse
from oracle_service.schemas import Observation

if TYPE_CHECKING:
    from oracle_service.jobs import JobRunner

log = logging.getLogger(__name__)

BATCH_DISCOUNT = 0.5


async def run_batch_job(runner: JobRunner, job_id: str, job: dict[str, Any], config: Any) -> None:
    chain, store = runner.chain, runner.store
    link = chain.links["claude"]
    if not isinstance(link, ClaudeLink) or not link.available:
        raise ConfigError(f"the claude link cannot answer: {link.status().detail}")

    waiting: dict[str, list[tuple[int, Query]]] = {}
    for idx, raw in store.pending(job_id):
        observation = Observation.model_validate_json(raw)
        scene = analyse(observation)
        prompt = build_prompt(scene, observation.prompt)
        pid = prompt_id(link.model, prompt)
        cached = chain.cache.get(pid) if chain.cache is not None else None
        if cached is not None:
            store.mark_done(job_id, idx, int(cached.action), cached.action.name, "cache")
            continue
        query = Query(observation, scene, prompt, link.model, pid)
        waiting.setdefault(pid.removeprefix("sha256:"), []).append((idx, query))
    if not waiting:
        return

    client = link.client()
    batch_id = job.get("batch_id")
    reservation = None
    if batch_id is None:
        requests = []
        worst = 0.0
        for custom_id, entries in waiting.items():
            prompt = entries[0][1].prompt
            messages = [{"role": "user", "content": prompt.user}]
            requests.append(
                {"custom_id": custom_id, "params": link.request_params(prompt.system, messages)}
            )
            size = len(prompt.system.encode()) + len(prompt.user.encode())
            worst += link.price.worst_case(size, link.options.max_tokens, BATCH_DISCOUNT)
        if link.ledger is not None:
            reservation = link.ledger.reserve(worst, calls=len(requests))
            if reservation is None:
                for entries in waiting.values():
                    for idx, _ in entries:
                        store.mark_failed(job_id, idx, "the LLM budget cannot cover the batch")
                return
        try:
            batch = await client.messages.batches.create(requests=requests)
        except BaseException:
            if reservation is not None and link.ledger is not None:
                link.ledger.release(reservation)
            raise
        batch_id = batch.id
        store.set_batch(job_id, batch_id)
        log.info("label job %s: message batch %s with %d prompts", job_id, batch_id, len(requests))

    try:
        while True:
            batch = await client.messages.batches.retrieve(batch_id)
            if batch.processing_status == "ended":
                break
            await asyncio.sleep(runner.batch_poll_interval)
    except asyncio.CancelledError:
        # Shutting down with the batch still running: the job resumes at the next start and
        # charges the real cost then, so this process's reservation must not linger.
        if reservation is not None and link.ledger is not None:
            link.ledger.release(reservation)
        raise

    usage = Usage()
    answered = 0
    async for item in await client.messages.batches.results(batch_id):
        entries = waiting.pop(item.custom_id, [])
        if not entries:
            continue  # an item done before a restart
        result = item.result
        if result.type != "succeeded":
            for idx, _ in entries:
                store.mark_failed(job_id, idx, f"batch result {result.type}")
            continue
        completion = completion_of(result.message)
        usage = usage + completion.usage
        answered += 1
        try:
            action = parse_action(completion.text)
        except UnparsableAnswer as exc:
            for idx, _ in entries:
                store.mark_failed(job_id, idx, str(exc))
            continue
        answer = Answer(
            action=action,
            rationale=extract_rationale(completion.text),
            source="claude",
            model=link.model,
        )
        if chain.cache is not None:
            chain.cache.set(entries[0][1].prompt_id, answer)
        link._log(entries[0][1], answer, completion)
        for idx, _ in entries:
            store.mark_done(job_id, idx, int(action), action.name, "claude")
    for entries in waiting.values():  # asked but absent from the results
        for idx, _ in entries:
            store.mark_failed(job_id, idx, "no result in the message batch")

    if link.ledger is not None:
        cost = link.price.cost(usage, BATCH_DISCOUNT)
        if reservation is not None:
            link.ledger.settle(reservation, cost, usage, calls=answered)
        else:  # the reservation went with the process that sent the batch
            link.ledger.charge(cost, usage, calls=answered)
