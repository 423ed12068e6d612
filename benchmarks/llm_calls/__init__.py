"""LLM calls per training run: the chain cache → surrogate → LLM against one LLM call per step.

The LLM is the fake Claude server of ``fakes`` (real Messages API on loopback) answering
after ``--latency`` seconds as the heuristic driver would, except for ``--noise`` of the prompts,
whose answer is replaced by another action. Which prompts are replaced is a function of the
prompt's text (a hash), so the same prompt always gets the same answer, as from a real LLM
asked at temperature 0, and "what the LLM would have said" is defined for every step, asked
or not.

What runs, all against one real oracle (``python -m oracle_service``, chain
``cache,surrogate,claude``) with a shared call budget:

1. **bootstrap**: ``--bootstrap`` observations of mixed heuristic/random driving are labeled by
   the LLM through ``POST /label``; a surrogate (XGBoost on scene features) is fitted on them
   and swapped in with ``PUT /backend`` at ``--min-confidence``;
2. **training**: a real DQN (``trainer.train``, the thesis's defaults, one env) for
   ``--timesteps`` steps, shaped by the oracle. The surrogate answers what it is sure of; the
   rest goes to the LLM while the budget allows, and once it is spent the surrogate's own guess
   answers (flagged ``fallback``). The budget is paced: every ``--refit-every`` steps the limit
   grows by an equal share of ``--calls`` and ``python -m surrogate.refit`` refits the surrogate
   on the bootstrap plus the distillation log (every LLM answer so far) and swaps it in;
3. **baseline**: the same training with the chain ``claude`` alone (one LLM call per step) for
   ``--baseline-steps`` steps; its wall time for the whole run is extrapolated from its rate.

Reported: LLM calls (the fake's own count) per ``--timesteps`` steps against the baseline's one
per step, who answered the steps, the agreement with what the LLM would have answered on every
step it was not asked (and with the noise-free heuristic), and the wall time of both.

The parts: :mod:`.teacher` (the fake LLM's mind), :mod:`.tally` (who answered each step),
:mod:`.phases` (bootstrap, refits, training), :mod:`.report` (text and plot), and the command
in :mod:`.__main__`::

    .venv/bin/python -m benchmarks.llm_calls [--timesteps 100000] [--calls 1000] [--json out.json]
"""

from __future__ import annotations

from benchmarks.llm_calls.teacher import NoisyTeacher

__all__ = ["NoisyTeacher"]
