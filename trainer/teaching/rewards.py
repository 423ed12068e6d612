"""The reward terms a teacher's answers make, one object per run and env index.

* :class:`Match` (``--shaping oracle``, the thesis's term, also called ``match``):
  ``r = w_env * r_env + w_llm * [a == a_oracle(s)]``. It is not potential-based (Ng, Harada
  and Russell, ICML 1999), so its optimum moves toward the teacher's choices, mistakes included.
* :class:`Match` fed by :class:`PlaceboTeacher` (``--shaping placebo``): the same reward form
  with a "teacher" drawn uniformly at random from a seeded generator; it asks no oracle. The
  control for the term's scale without its information.
* :class:`LookBackAdvice` (``--shaping advice``): potential-based advice (Wiewiora, Cottrell and
  Elkan, ICML 2003), in its *look-back* form, which needs no change of action selection.
  With the potential ``Phi(s, a) = [a == a_oracle(s)]`` the term given for the transition of
  step ``t`` is ``F_t = w_llm * (Phi(s_t, a_t) - Phi(s_{t-1}, a_{t-1}) / gamma)``, where
  ``Phi(s_{-1}, a_{-1}) = 0`` at an episode's start and ``Phi`` of the action that ends an
  episode by termination counts as 0 (the absorbing state's potential).

  *Proof sketch.* Sum the discounted terms from step ``t`` on:
  ``sum_k gamma^k F_{t+k} = w_llm * (lim gamma^K Phi_{t+K} - Phi_{t-1} / gamma)``; the sum
  telescopes. With termination (``Phi`` = 0 at the end) or ``gamma < 1`` and bounded ``Phi``
  the first part vanishes, so the shaped return of every action ``a_t`` taken in ``s_t`` is
  the env's return minus ``w_llm * Phi(s_{t-1}, a_{t-1}) / gamma``, a quantity fixed before
  ``a_t`` is chosen. It shifts the values of all actions in ``s_t`` alike, so the greedy
  policy, and the optimal one, are the env reward's (scaled by ``w_env > 0``): no change of
  action selection is needed, unlike look-ahead advice, whose learned values must be corrected
  by ``Phi(s, a)`` when acting. The shift depends on the previous step, which the Q-function
  does not see; where several predecessors lead to one state the shift is their average, and
  the invariance holds in expectation over the visited predecessors (Wiewiora et al. show it
  empirically for look-back advice). Time-limit truncation is not termination: the last step
  keeps its term, as its value is bootstrapped.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from oracle_service.contract.schemas import ACTION_NAMES


def _matches(action: Any, rec: Mapping[str, Any] | None) -> float:
    if rec is None:
        return 0.0
    return 1.0 if int(np.asarray(action).item()) == int(rec["action"]) else 0.0


class RewardTerm:
    """The reward of a step from the env's reward and the teacher's answer for the state
    acted in (None: no answer, the env reward alone). ``index``: the env in a vector env."""

    name = "none"

    def __init__(self, env_weight: float = 1.0, llm_weight: float = 0.0) -> None:
        if env_weight < 0 or llm_weight < 0:
            raise ValueError(f"weights must be >= 0, got {env_weight}, {llm_weight}")
        self.env_weight = env_weight
        self.llm_weight = llm_weight

    def __call__(
        self,
        index: int,
        env_reward: float,
        action: Any,
        rec: Mapping[str, Any] | None,
        terminated: bool = False,
        ended: bool = False,
    ) -> tuple[float, float]:
        """(reward, teacher term's indicator); ``terminated``: the step ended its episode
        by termination; ``ended``: by termination or truncation."""
        return float(env_reward), 0.0


class EnvReward(RewardTerm):
    """No teacher term: the env's reward as it is (``--shaping none`` with a teaching aid)."""


class Match(RewardTerm):
    """``w_env * r_env + w_llm * [a == a_oracle]``; without an answer, the env reward alone."""

    name = "match"

    def __call__(
        self,
        index: int,
        env_reward: float,
        action: Any,
        rec: Mapping[str, Any] | None,
        terminated: bool = False,
        ended: bool = False,
    ) -> tuple[float, float]:
        if rec is None:
            return float(env_reward), 0.0
        matched = _matches(action, rec)
        return self.env_weight * float(env_reward) + self.llm_weight * matched, matched


class LookBackAdvice(RewardTerm):
    """``w_env * r_env + w_llm * (Phi_t - Phi_{t-1} / gamma)`` (module docstring)."""

    name = "advice"

    def __init__(self, env_weight: float, llm_weight: float, gamma: float, n_envs: int) -> None:
        super().__init__(env_weight, llm_weight)
        if not 0 < gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        self.gamma = gamma
        self.previous = np.zeros(n_envs)  # Phi(s_{t-1}, a_{t-1}) of each env's episode

    def __call__(
        self,
        index: int,
        env_reward: float,
        action: Any,
        rec: Mapping[str, Any] | None,
        terminated: bool = False,
        ended: bool = False,
    ) -> tuple[float, float]:
        phi = _matches(action, rec)
        now = 0.0 if terminated else phi  # the absorbing state's potential is 0
        term = now - self.previous[index] / self.gamma
        self.previous[index] = 0.0 if ended else phi  # a new episode starts from 0
        return self.env_weight * float(env_reward) + self.llm_weight * term, phi

    def state(self) -> list[float]:
        return [float(x) for x in self.previous]

    def restore(self, previous: Sequence[float]) -> None:
        if len(previous) == len(self.previous):
            self.previous[:] = previous


def reward_term(shaping: str, env_weight: float, llm_weight: float, gamma: float, n_envs: int
                ) -> RewardTerm:  # fmt: skip
    """The term of ``TrainConfig.shaping`` (``oracle`` and ``placebo`` share :class:`Match`)."""
    if shaping in ("oracle", "placebo"):
        return Match(env_weight, llm_weight)
    if shaping == "advice":
        return LookBackAdvice(env_weight, llm_weight, gamma, n_envs)
    if shaping == "none":
        return EnvReward()
    raise ValueError(f"no reward term for shaping {shaping!r}")


class PlaceboTeacher:
    """Answers like the oracle's ``/recommend/batch`` with actions drawn uniformly at random:
    the placebo's "teacher". Call ``k`` of a run draws from ``default_rng([seed, k])``, so a
    resumed run (its call count restored) continues the same stream. Asks nothing of anyone."""

    def __init__(self, seed: int) -> None:
        self.seed = seed
        self.calls = 0

    def recommend_batch(self, bodies: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
        rng = np.random.default_rng([self.seed, self.calls])
        self.calls += 1
        actions = rng.integers(0, len(ACTION_NAMES), size=len(bodies))
        return [
            {"action": int(a), "label": ACTION_NAMES[int(a)], "source": "placebo", "unsafe": []}
            for a in actions
        ]

    def recommend(self, body: Mapping[str, Any]) -> dict[str, Any]:
        return self.recommend_batch([body])[0]

    def stats(self) -> dict[str, Any]:
        return {"placebo_calls": self.calls}

    def restore(self, stats: Mapping[str, Any]) -> None:
        self.calls = int(stats.get("placebo_calls", 0))

    def close(self) -> None:
        """Nothing to close (the interface of :class:`trainer.client.OracleClient`)."""
