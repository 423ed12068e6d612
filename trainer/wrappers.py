"""Reward shaping by the oracle: ``r = w_env * r_env + w_llm * [a == a_oracle]``.

The recommendation for a state is requested in a background thread as soon as the state exists
(right after ``reset`` or ``step`` returned it) or, in the vectorized wrapper, as soon as the
actions for it went out to the envs; either way the HTTP round trip is hidden behind work the
step does anyway, and ``step`` collects the answer when it needs it. If the oracle does
not answer within ``timeout`` (down, slow, refusing), the step gets the env reward alone
(``info["oracle_source"] == "miss"``), the miss is counted and logged; with ``required=True``
the step raises :class:`OracleMissed` instead.

* :class:`OracleShapedReward` wraps one gymnasium env (and passes ``check_env``).
* :class:`OracleRequestInfo` + :class:`OracleShapedVecEnv` do the same for an SB3 ``VecEnv``
  (sub-envs possibly in other processes) with one ``/recommend/batch`` call per vector step.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

import gymnasium as gym
import numpy as np

from oracle_service.contract.schemas import ACTION_NAMES
from trainer.client import OracleClient
from trainer.errors import OracleMissed, OracleRequestFailed
from trainer.observation import OracleObserver
from trainer.teaching.guide import Guide
from trainer.teaching.rewards import Match, RewardTerm

log = logging.getLogger(__name__)

ENV_WEIGHT = 0.7  # the thesis's weights
LLM_WEIGHT = 0.3


class _MissLog:
    """Counts misses; logs the first and then every 100th, not every step."""

    def __init__(self) -> None:
        self.count = 0

    def record(self, why: str) -> None:
        self.count += 1
        if self.count == 1 or self.count % 100 == 0:
            log.warning("oracle missed %d step(s) so far; last: %s", self.count, why)


def _action_name(action: Any) -> str:
    return ACTION_NAMES[int(np.asarray(action).item())]


class _Asker:
    """What both shaping wrappers do with the oracle: ask in a background thread, collect the
    answer within ``timeout`` (or count a miss, or raise :class:`OracleMissed` when
    ``required``), and shape the rewards with it, counting asked and matched steps."""

    def __init__(
        self,
        *,
        env_weight: float,
        llm_weight: float,
        timeout: float,
        required: bool,
        term: RewardTerm | None = None,
        parts: tuple[Any, ...] = (),
    ) -> None:
        if env_weight < 0 or llm_weight < 0:
            raise ValueError(f"weights must be >= 0, got {env_weight}, {llm_weight}")
        self.env_weight = env_weight
        self.llm_weight = llm_weight
        # The reward term (trainer.teaching.rewards; the thesis's match by default) and the
        # other objects whose counts a checkpoint keeps (their stats() and restore()).
        self.term = term if term is not None else Match(env_weight, llm_weight)
        self.parts = parts
        self.timeout = timeout  # [s] to wait for a prefetched answer at step time
        self.required = required
        self.misses = _MissLog()
        self.asked = 0
        self.matched = 0
        self.sources: Counter[str] = Counter()  # answers per link of the chain (cache, heuristic …)
        self.deferred = 0  # answers a stand-in gave while the teacher was asked in the background
        self.wait_seconds = 0.0  # time the steps spent waiting for the oracle
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="oracle-prefetch")
        self._pending: Future[Any] | None = None
        self._unasked = "no request was made for this state"

    def ask(self, request: Callable[[Any], Any], body: Any) -> None:
        """Send ``request(body)`` now; its answer is what the next :meth:`collect` returns."""
        self.drop()
        self._pending = self._pool.submit(request, body)

    def drop(self, why: str = "no request was made for this state") -> None:
        """Forget the pending request: the next :meth:`collect` is a miss, for ``why``."""
        if self._pending is not None:
            self._pending.cancel()
        self._pending, self._unasked = None, why

    def collect(self) -> Any | None:
        """The answer of the last request, or None (a miss) if it failed or took too long."""
        pending, self._pending = self._pending, None
        if pending is None:
            why = self._unasked
        else:
            start = time.perf_counter()
            try:
                return pending.result(timeout=self.timeout)
            except FutureTimeout:
                why = f"no answer within {self.timeout:g} s"
            except OracleRequestFailed as exc:
                why = str(exc)
            finally:
                self.wait_seconds += time.perf_counter() - start
        if self.required:
            raise OracleMissed(f"the oracle gave no recommendation: {why}")
        self.misses.record(why)
        return None

    def shape(
        self,
        env_reward: float,
        action: Any,
        rec: dict[str, Any] | None,
        index: int = 0,
        terminated: bool = False,
        ended: bool = False,
    ) -> tuple[float, dict[str, Any]]:
        """The shaped reward of one step and the ``info`` entries that explain it
        (``index``: the env of a vector env; ``terminated``/``ended``: how the step ended its
        episode, for a term with memory)."""
        value, llm_reward = self.term(index, env_reward, action, rec, terminated, ended)
        self.asked += rec is not None
        self.matched += llm_reward == 1.0
        if rec is not None:
            self.sources[str(rec.get("source", "unknown"))] += 1
            self.deferred += bool(rec.get("deferred", False))
        return value, {
            "env_reward": float(env_reward),
            "llm_reward": llm_reward,
            "oracle_source": rec["source"] if rec is not None else "miss",
        }

    def stats(self) -> dict[str, Any]:
        return {
            "oracle_asked": self.asked,
            "oracle_missed": self.misses.count,
            "oracle_matched": self.matched,
            "oracle_agreement": self.matched / self.asked if self.asked else 0.0,
            # The oracle's share of the critical path: time the env step waited for an answer.
            "oracle_wait_s": round(self.wait_seconds, 3),
            "oracle_sources": dict(self.sources),
            "oracle_deferred": self.deferred,
            **{k: v for part in self.parts for k, v in part.stats().items()},
        }

    def restore(self, stats: Mapping[str, Any]) -> None:
        """Continue the counts of :meth:`stats` saved with a checkpoint (a resumed run)."""
        self.asked = int(stats.get("oracle_asked", 0))
        self.matched = int(stats.get("oracle_matched", 0))
        self.misses.count = int(stats.get("oracle_missed", 0))
        self.wait_seconds = float(stats.get("oracle_wait_s", 0.0))
        self.sources = Counter({str(k): int(v) for k, v in stats.get("oracle_sources", {}).items()})
        self.deferred = int(stats.get("oracle_deferred", 0))
        for part in self.parts:
            part.restore(stats)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


class OracleShapedReward(gym.Wrapper):
    """Shapes one env's reward with the oracle's recommendation for the state acted in.

    It holds a live client and a prefetch thread, so it does not record its constructor
    arguments: an env spec cannot re-make it (``check_env(..., skip_close_check=True)``).
    """

    def __init__(
        self,
        env: gym.Env,
        client: OracleClient,
        *,
        env_weight: float = ENV_WEIGHT,
        llm_weight: float = LLM_WEIGHT,
        prompt: str = "full",
        timeout: float = 5.0,  # [s] to wait for a prefetched answer at step time
        required: bool = False,
    ) -> None:
        super().__init__(env)
        self.oracle = _Asker(
            env_weight=env_weight, llm_weight=llm_weight, timeout=timeout, required=required
        )
        self.client = client
        self.prompt = prompt
        self.observer = OracleObserver(env)

    def _prefetch(self, last_action: str | None) -> None:
        body = self.observer.observe(last_action)  # built now, from the state that exists now
        body["prompt"] = self.prompt
        self.oracle.ask(self.client.recommend, body)

    def reset(self, **kwargs: Any) -> Any:
        self.oracle.drop()
        obs, info = self.env.reset(**kwargs)
        self._prefetch(None)
        return obs, info

    def step(self, action: Any) -> Any:
        rec = self.oracle.collect()
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        ended = bool(terminated or truncated)
        shaped, explained = self.oracle.shape(
            float(env_reward), action, rec, terminated=bool(terminated), ended=ended
        )
        info = {**info, **explained, "oracle_action": rec["action"] if rec is not None else None}
        if not (terminated or truncated):
            self._prefetch(_action_name(action))
        return obs, shaped, terminated, truncated, info

    def close(self) -> None:
        self.oracle.close()
        super().close()


def shape(
    env_reward: float,
    action: Any,
    rec: dict[str, Any] | None,
    env_weight: float = ENV_WEIGHT,
    llm_weight: float = LLM_WEIGHT,
) -> tuple[float, float]:
    """(shaped reward, llm reward); without a recommendation, the env reward alone (the
    thesis's term, :class:`trainer.teaching.rewards.Match`)."""
    return Match(env_weight, llm_weight)(0, env_reward, action, rec)


class OracleRequestInfo(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Puts the oracle request body of the state just reached in ``info["oracle_request"]``
    (so that a vectorized wrapper can ask for sub-envs that live in other processes)."""

    def __init__(self, env: gym.Env, prompt: str = "full") -> None:
        gym.utils.RecordConstructorArgs.__init__(self, prompt=prompt)
        gym.Wrapper.__init__(self, env)
        self.observer = OracleObserver(env)
        self.prompt = prompt

    def _body(self, last_action: str | None) -> dict[str, Any]:
        body = self.observer.observe(last_action)
        body["prompt"] = self.prompt
        return body

    def reset(self, **kwargs: Any) -> Any:
        obs, info = self.env.reset(**kwargs)
        return obs, {**info, "oracle_request": self._body(None)}

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return (
            obs,
            reward,
            terminated,
            truncated,
            {**info, "oracle_request": self._body(_action_name(action))},
        )


def _vec_env_wrapper_base() -> type:
    from stable_baselines3.common.vec_env import VecEnvWrapper

    return VecEnvWrapper


class OracleShapedVecEnv(_vec_env_wrapper_base()):  # type: ignore[misc]
    """One ``/recommend/batch`` call per vector step, prefetched while the envs step.

    The bodies of the states a step reached are sent in :meth:`step_async`, right after the
    agent's actions for them went out to the envs, rather than the moment the states arrive:
    the request thread's CPU work (building, sending and parsing the HTTP exchange) then runs
    beside the env step and the overlapped gradient step, not between the states' arrival and
    the next actions, where it took the GIL from the agent and the envs waited for both
    (measured 5-11% more steps/s with one env, same trajectories, BENCHMARKS.md). The answer
    still has the whole env step to arrive. After :meth:`reset` the bodies are sent at once.
    With a ``guide`` (:class:`trainer.teaching.guide.Guide`: the jump-start's guide, the
    shield) the answer for a state is needed before its action goes out: the bodies are sent
    as soon as the states arrive, and :meth:`step_async` waits for the answer, lets the guide
    turn the agent's actions into the executed ones and sends those. ``info["executed_action"]``
    then says what was executed (the replay buffer stores it) and ``info["oracle_action"]``
    the oracle's answer for the state acted in (the distillation loss reads it). ``client`` is
    anything with ``recommend_batch`` (the placebo's :class:`~trainer.teaching.rewards.
    PlaceboTeacher` too); ``term`` the reward term (the thesis's match by default).

    Every sub-env must be wrapped in :class:`OracleRequestInfo`.
    """

    def __init__(
        self,
        venv: Any,
        client: Any,
        *,
        env_weight: float = ENV_WEIGHT,
        llm_weight: float = LLM_WEIGHT,
        timeout: float = 5.0,
        required: bool = False,
        term: RewardTerm | None = None,
        guide: Guide | None = None,
        parts: tuple[Any, ...] = (),
    ) -> None:
        super().__init__(venv)
        self.guide = guide
        self.oracle = _Asker(
            env_weight=env_weight,
            llm_weight=llm_weight,
            timeout=timeout,
            required=required,
            term=term,
            parts=(*parts, *((guide,) if guide is not None else ())),
        )
        self.client = client
        self._next: list[dict[str, Any] | None] | None = None  # bodies to ask at step_async
        self._actions: np.ndarray | None = None
        self._answers: Any = None  # with a guide: the answers the executed actions came from

    def _prefetch(self, bodies: list[dict[str, Any] | None]) -> None:
        if any(b is None for b in bodies):
            self.oracle.drop("a sub-env gave no oracle_request (wrap it in OracleRequestInfo)")
        else:
            self.oracle.ask(self.client.recommend_batch, bodies)

    def reset(self) -> Any:
        obs = self.venv.reset()
        self._next = None
        if self.guide is not None:
            self.guide.decisions[:] = 0
        self._prefetch([info.get("oracle_request") for info in self.venv.reset_infos])
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)
        if self.guide is not None:
            self._answers = self.oracle.collect()
            self._actions = self.guide.act(self._actions, self._answers)
            self.venv.step_async(self._actions)
            return
        self.venv.step_async(actions)
        if self._next is not None:
            bodies, self._next = self._next, None
            self._prefetch(bodies)

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        recs = self._answers if self.guide is not None else self.oracle.collect()
        actions = self._actions if self._actions is not None else np.zeros(len(rewards), int)
        shaped = np.array(rewards, dtype=np.float32)
        next_bodies: list[dict[str, Any] | None] = []
        for i, info in enumerate(infos):
            rec = recs[i] if recs is not None else None
            ended = bool(dones[i])
            terminated = ended and not info.get("TimeLimit.truncated", False)
            shaped[i], explained = self.oracle.shape(
                rewards[i], actions[i], rec, index=i, terminated=terminated, ended=ended
            )
            info.update(explained)
            info["oracle_action"] = int(rec["action"]) if rec is not None else None
            if self.guide is not None:
                info["executed_action"] = int(actions[i])
            # After an automatic reset the next state is the reset's, reported in reset_infos.
            source = self.venv.reset_infos[i] if dones[i] else info
            next_bodies.append(source.get("oracle_request"))
        if self.guide is not None:
            self.guide.stepped(dones)
            self._prefetch(next_bodies)  # asked now: the next actions wait for the answers
        else:
            self._next = next_bodies  # asked at the next step_async (see the class docstring)
        return obs, shaped, dones, infos

    def close(self) -> None:
        self.oracle.close()
        self.venv.close()


def shaping_wrapper(env: Any) -> Any:
    """The shaping wrapper (:class:`OracleShapedReward` or :class:`OracleShapedVecEnv`) that
    ``env`` is or holds, or None."""
    seen: Callable[[Any], Any] = lambda e: getattr(e, "venv", None) or getattr(e, "env", None)  # noqa: E731
    while env is not None and not isinstance(env, OracleShapedReward | OracleShapedVecEnv):
        env = seen(env)
    return env


def shaped_stats(env: Any) -> dict[str, Any]:
    """Asked / matched / missed / per-source counts of the shaping wrapper in ``env``."""
    wrapper = shaping_wrapper(env)
    return {} if wrapper is None else wrapper.oracle.stats()
