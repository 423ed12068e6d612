"""What the tests share, one concept a module (fixtures built on them are in ``tests/conftest.py``).

* :mod:`tests.helpers.processes` — ``free_port`` and :class:`OracleProcess`, a real
  ``python -m oracle_service`` on loopback started by the project's one launcher
  (:mod:`common.processes`) with the trainer's oracle command;
* :mod:`tests.helpers.servers` — the real ``redis-server`` and nginx of ``fakes.servers``, found
  or skipped (failed under CI) when not installed;
* :mod:`tests.helpers.app` — the oracle app in-process, its real lifespan and middleware, behind
  an ``httpx`` client (async) or Starlette's ``TestClient`` (sync);
* :mod:`tests.helpers.llm` — the fake Claude as the tests point the oracle at it: model, answer,
  settings and environment, the app with the LLM tests' defaults, the fake's cost;
* :mod:`tests.helpers.stores` — the fixture of a store's contract suite that yields both its
  implementations, the embedded one and the Redis one on a real ``redis-server``;
* :mod:`tests.helpers.jobs` — ``wait_done`` and ``results`` of a ``/label`` job, sync and async;
* :mod:`tests.helpers.waits` — ``wait_for``: a condition asked until it holds, with a deadline,
  instead of a fixed sleep;
* :mod:`tests.helpers.study` — a finished evaluation's folder, for the study's readers;
* :mod:`tests.helpers.browser` — headless Chromium over the DevTools protocol;
* :mod:`tests.helpers.tiers` — which tests are ``slow`` (they start processes or train), and
  the check that a test left in the fast tier starts none.
"""
