"""Agreement with an LLM that reads only the prompt, with its latency off the training path.

The teacher is the fake Claude of ``fakes`` (the real Messages API on loopback) answering after
``--latency`` seconds with :class:`fakes.teacher.PromptTeacher` (``--profile assertive`` by
default): its answer is computed from the prompt text alone, with rules that are learnable but
are not the heuristic's. Because it is a pure function of the prompt, what it would answer is
known for every training step, asked or not.

What runs, against one real oracle (``python -m oracle_service``, chain
``cache,surrogate,claude,heuristic`` in ``--mode async``) under a call budget of ``--calls``:

1. **bootstrap**: ``--bootstrap`` observations of mixed heuristic/random driving
   (:mod:`benchmarks.async_teacher.states`) labeled by the teacher (``POST /label``);
2. **first model**: one round of the distiller (``python -m surrogate.distill``) fits a
   surrogate on them and swaps it in (the benchmark stops if it does not);
3. **training**: a real DQN (``trainer.train``, thesis defaults, one env) for ``--timesteps``
   steps, with the distiller watching the distillation log (``--watch``, a round every
   ``--distill-every`` new labels, or on at least a fifth of that many while the budget is
   spent: here, once each tranche's calls are answered and after the last; swapping only a
   model that is not worse). Every step is
   answered at once (cache, or the surrogate; ``deferred`` when the teacher is asked in the
   background). The budget grows by an equal share every ``--tranche-every`` steps, so the
   teacher's calls spread over the first ``--pace`` of the run (by default its first quarter:
   the models of the first steps, fitted on few labels, cost the run's figure most, and what_if
   found that pace the best for 1,000 calls). Every answer served is recorded with its request.
4. **scores**: the agreement, the share of *all* training steps whose answer as served equals
   the teacher's answer for that step's prompt; beside it, on the same recorded steps, two
   baselines: a surrogate fitted on ``--free-labels`` heuristic labels (no LLM call; scored
   offline: it is stateless), and the chain without the distiller (the first model for the
   whole run): a fresh oracle replayed the recorded requests at their recorded times, with the
   same budget pace (``--no-replay`` skips it; it takes as long as the training, on little CPU).

The bootstrap, the first model and the budget's pacer are the study's own, as its ``rl+async``
runs have them (:mod:`trainer.study.async_run`; the work directory has their layout, see
:mod:`benchmarks.async_teacher.phases`): the benchmark is such a run, recorded step by step.
Every phase is resumable: a rerun with the same ``--workdir`` skips what is done and resumes the
training from its last checkpoint. The command::

    .venv/bin/python -m benchmarks.async_teacher [--timesteps 100000] [--calls 1000] \\
        [--workdir runs/bench/async_teacher] [--json out.json]

The throughput side (steps/s in async mode against the in-process heuristic chain) is
``benchmarks/async_throughput.py``. What other budgets, paces and fits would have given on the
same recorded steps, simulated offline, is :mod:`benchmarks.async_teacher.what_if`; how well a
surrogate learns the teacher from N random labels, :mod:`benchmarks.async_teacher.learnability`.
"""
