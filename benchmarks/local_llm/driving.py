"""Teachers driving themselves: ``trainer.evaluate``'s ``llm`` policy, episode chunk by chunk.

Each driver is a real oracle (``python -m oracle_service``, :func:`trainer.oracle_process.
local_oracle`) whose answer is the action taken at every decision: the ``heuristic`` chain, or
``openai,heuristic`` pointed at an OpenAI-compatible server (the local model, or a fake serving
the ``careful`` or ``assertive`` prompt teacher) with ``ORACLE_LLM_STRUCTURED`` set. A call
that fails (a timeout, an answer neither read) is answered by the heuristic, marked
``fallback``; the oracle's ``GET /metrics`` counts the answers by source and fallback, and each
chunk records its share, so that how much of the driving was the model's is said beside it.

The episodes are driven by :func:`trainer.evaluate.evaluate` (its definitions of success, mean
speed and lane changes per minute), ``chunk`` episodes at a time (side by side, one
``/recommend/batch`` per decision), seeds ``seed0 + k``: ``train`` is the trainer's training
setting (``EnvConfig`` defaults, the thesis study's), ``dilu`` DiLu's preset. Every chunk is a
record item (:mod:`benchmarks._record`) written when it ends, so that a rerun drives
only the seeds not yet driven; it keeps its wall time, this process's CPU (the envs and the
evaluation) and, for the local model started here, the server's CPU (:func:`costs_of`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from benchmarks._record import Record
from benchmarks.local_llm.answers import HEURISTIC, Endpoint
from trainer.evaluate import OraclePolicy, connect, evaluate, resolve_env_config
from trainer.oracle_process import local_oracle

SETTINGS: dict[str, str | None] = {"train": None, "dilu": "dilu"}  # setting -> preset
FIELDS = ("setting", "driver", "seed0")  # a chunk's identity in the record
LLM_TIMEOUT_S = 60.0  # [s] the driving oracle's ORACLE_LLM_TIMEOUT: a queue of calls waits


def answer_counts(metrics_text: str) -> Counter[str]:
    """``{"openai": n, "heuristic (fallback)": m, ...}``: ``oracle_answers_total`` of an
    oracle's ``GET /metrics`` text, by source and fallback."""
    from prometheus_client.parser import text_string_to_metric_families

    counts: Counter[str] = Counter()
    for family in text_string_to_metric_families(metrics_text):
        if family.name != "oracle_answers":
            continue
        for sample in family.samples:
            if sample.name != "oracle_answers_total":
                continue
            fallback = sample.labels.get("fallback") == "true"
            label = sample.labels.get("source", "?") + (" (fallback)" if fallback else "")
            counts[label] += int(sample.value)
    return counts


def oracle_settings(endpoint: Endpoint, mode: str) -> dict[str, str]:
    """The settings of an oracle whose ``openai`` link asks ``endpoint`` in ``mode``."""
    return {
        "OPENAI_BASE_URL": endpoint.base_url,
        "OPENAI_API_KEY": endpoint.api_key,
        "ORACLE_OPENAI_MODEL": endpoint.model,
        "ORACLE_LLM_STRUCTURED": mode,
        "ORACLE_LLM_TIMEOUT": f"{LLM_TIMEOUT_S:g}",
    }


@contextlib.contextmanager
def oracle_for(driver: str, endpoints: dict[str, Endpoint], mode: str) -> Iterator[str]:
    """A running oracle whose answers are ``driver``'s; yields its URL."""
    if driver == HEURISTIC:
        with local_oracle(chain="heuristic") as url:
            yield url
        return
    endpoint = endpoints.get(driver)
    if endpoint is None:
        raise ValueError(f"unknown driver {driver!r}; expected heuristic or {sorted(endpoints)}")
    with local_oracle(None, "openai,heuristic", **oracle_settings(endpoint, mode)) as url:
        yield url


def chunks(seeds: Sequence[int], size: int) -> list[list[int]]:
    """``seeds`` (sorted) in runs of consecutive seeds, each at most ``size`` long."""
    out: list[list[int]] = []
    for seed in sorted(seeds):
        if out and seed == out[-1][-1] + 1 and len(out[-1]) < size:
            out[-1].append(seed)
        else:
            out.append([seed])
    return out


def driven_seeds(record: Record, setting: str, driver: str) -> set[int]:
    return {
        e["seed"] for item in record.select(setting=setting, driver=driver)
        for e in item["episodes"]
    }  # fmt: skip


def drive(
    driver: str,
    settings: Sequence[str],
    seeds: Sequence[int],
    endpoints: dict[str, Endpoint],
    record: Record,
    progress: Callable[[str], None],
    *,
    mode: str = "json_object",
    chunk: int = 5,
    deadline: float = float("inf"),
) -> int:
    """Drive every seed of ``seeds`` in each of ``settings`` that ``record`` lacks for
    ``driver``, one oracle for all of them; returns the episodes driven."""
    todo = {
        s: chunks(sorted(set(seeds) - driven_seeds(record, s, driver)), chunk) for s in settings
    }
    if not any(todo.values()):
        return 0
    driven = 0
    with oracle_for(driver, endpoints, mode) as url, connect(
        url, timeout=LLM_TIMEOUT_S * 4, ready_timeout=30.0
    ) as client:  # fmt: skip
        for setting, runs in todo.items():
            env_config, _ = resolve_env_config([], "highway", preset=SETTINGS[setting])
            for run in runs:
                if time.monotonic() > deadline:
                    return driven
                before = answer_counts(client.metrics())
                start, cpu = time.monotonic(), time.process_time()
                clock = endpoints[driver].cpu_seconds if driver in endpoints else None
                server = clock() if clock is not None else None
                results = evaluate({"llm": OraclePolicy()}, env_config, len(run), run[0],
                                   client, prompt="full", batch=len(run))  # fmt: skip
                sources = answer_counts(client.metrics()) - before
                episodes = [
                    {k: v for k, v in dataclasses.asdict(r).items() if k != "actions"}
                    for r in results
                ]
                item = {"setting": setting, "driver": driver, "seed0": run[0],
                        "mode": mode if driver != HEURISTIC else "-",
                        "episodes": episodes, "sources": dict(sources),
                        "wall_s": round(time.monotonic() - start, 1),
                        "driver_cpu_s": round(time.process_time() - cpu, 2)}  # fmt: skip
                if clock is not None and server is not None:  # the local model started here
                    item["server_cpu_s"] = round(clock() - server, 2)
                record.add(item)
                driven += len(run)
                crashed = sum(e["crashed"] for e in episodes)
                progress(f"driving {driver} in {setting}: seeds {run[0]}..{run[-1]} "
                         f"({crashed} crashed; answers {dict(sources)})")  # fmt: skip
    return driven


def episodes_of(record: Record, setting: str, driver: str, seeds: Sequence[int]) -> list[Any]:
    """The recorded episodes of ``driver`` in ``setting`` whose seed is in ``seeds``."""
    wanted = set(seeds)
    return sorted(
        (e for item in record.select(setting=setting, driver=driver) for e in item["episodes"]
         if e["seed"] in wanted),
        key=lambda e: e["seed"],
    )  # fmt: skip


def sources_of(record: Record, setting: str, driver: str) -> Counter[str]:
    total: Counter[str] = Counter()
    for item in record.select(setting=setting, driver=driver):
        total.update(item["sources"])
    return total


def costs_of(record: Record, setting: str, driver: str) -> dict[str, float]:
    """Wall seconds, this process's CPU seconds and the server's (where recorded) over every
    recorded chunk of ``driver`` in ``setting``, and the decisions they drove."""
    items = list(record.select(setting=setting, driver=driver))
    out = {
        "wall_s": sum(i["wall_s"] for i in items),
        "driver_cpu_s": sum(i.get("driver_cpu_s", 0.0) for i in items),
        "decisions": sum(e["decisions"] for i in items for e in i["episodes"]),
    }
    if any("server_cpu_s" in i for i in items):
        out["server_cpu_s"] = sum(i.get("server_cpu_s", 0.0) for i in items)
    return {k: round(v, 2) for k, v in out.items()}
