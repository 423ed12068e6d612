"""What the benchmarks share: ports, readiness, real highway-env observations."""

from __future__ import annotations

import socket
import time
from typing import Any

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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
