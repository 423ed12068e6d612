"""What the benchmarks share: ports, readiness, the cache warm-up, real highway-env observations."""

from __future__ import annotations

import json
import os
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from common.processes import free_port

__all__ = ["free_port", "observations", "save_result", "wait_ready", "warm"]


def wait_ready(url: str, timeout: float = 30.0) -> float:
    """Seconds until ``url/ready`` answered 200; RuntimeError after ``timeout``."""
    start = time.perf_counter()
    while time.perf_counter() - start < timeout:
        try:
            if httpx.get(url + "/ready", timeout=1.0).status_code == 200:
                return time.perf_counter() - start
        except httpx.TransportError:
            pass
        time.sleep(0.01)
    raise RuntimeError(f"{url} not ready after {timeout}s")


def warm(url: str, bodies: list[dict[str, Any]], timeout: float = 10.0) -> None:
    """Ask each body once, then again until every answer comes from the cache: the cache's
    writes are deferred, so a read straight after the first answer may not see it yet."""
    with httpx.Client(base_url=url, timeout=60) as client:
        for body in bodies:
            client.post("/recommend", json=body).raise_for_status()
        deadline = time.monotonic() + timeout
        while (sources := {client.post("/recommend", json=b).json()["source"] for b in bodies}) != {
            "cache"
        }:
            if time.monotonic() > deadline:
                raise RuntimeError(f"warm-up of {url} did not fill its cache: sources {sources}")
            time.sleep(0.1)


def observations(
    n: int, seed: int, density: float = 2.0, last_action: str | None = "IDLE"
) -> list[dict[str, Any]]:
    """``n`` oracle request bodies from random driving on highway-fast-v0 (4 lanes).
    ``last_action=None``: each body names the random action taken before it."""
    import gymnasium as gym
    import highway_env  # noqa: F401
    import numpy as np

    from trainer.observation import OracleObserver

    env = gym.make("highway-fast-v0", config={"lanes_count": 4, "vehicles_density": density})
    env.reset(seed=seed)
    observer = OracleObserver(env)
    rng = np.random.default_rng(seed)
    out: list[dict[str, Any]] = []
    previous: int | str | None = last_action
    while len(out) < n:
        out.append(observer.observe(previous))
        action = int(rng.integers(5))
        previous = last_action if last_action is not None else action
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    env.close()
    return out


RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> str:
    """``"<cpu model>, <n> cores, <arch>"`` of this box."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, {platform.machine()}"


def _module(name: str) -> str:
    """The module this process runs as (``python -m benchmarks.async_teacher.what_if`` saves
    ``async_teacher_what_if``), else the one ``name`` is called after."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and spec.name.startswith("benchmarks."):
        return spec.name.removesuffix(".__main__")
    return f"benchmarks.{name.split('-')[0]}"


def save_result(name: str, report: dict[str, Any], extra_path: Path | str | None = None) -> Path:
    """Write ``report`` with when, where and how it was measured to ``benchmarks/results/<name>
    .json`` (what ``python -m benchmarks.summary`` puts into BENCHMARKS.md), and to
    ``extra_path`` too when given."""
    payload = {
        **report,
        "_meta": {
            "benchmark": name,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "machine": machine(),
            "python": platform.python_version(),
            "command": " ".join(["python -m", _module(name), *map(shlex.quote, sys.argv[1:])]),
        },
    }
    from common.files import write_atomically

    text = json.dumps(payload, indent=2) + "\n"
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.json"
    write_atomically(path, text)
    if extra_path is not None:
        write_atomically(Path(extra_path), text)
    return path


def publish(
    name: str, report: dict[str, Any], headline: str, extra_path: Path | str | None = None
) -> Path:
    """Print ``report`` as JSON and then its ``headline`` (the figures in words), and
    :func:`save_result` it."""
    print(json.dumps(report, indent=2))
    print(f"\n{headline}")
    return save_result(name, report, extra_path)
