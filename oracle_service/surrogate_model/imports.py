"""Importing imbalanced-learn for a model's first load without scikit-learn's test utilities.

Every model file holds an imbalanced-learn pipeline, so a first load imports imbalanced-learn.
Its ``sklearn_compat`` shim imports, for the test helpers it re-exports, scikit-learn's
``estimator_checks`` and ``_test_common.instance_generator`` — and with them pytest and most of
scikit-learn: 0.2 s of CPU of a first load here, for functions the oracle never calls. While
:func:`import_imbalanced_learn` imports it, those two modules are placeholders (only where
nothing imported them before) whose functions import the real module when first called and
hand the call over; once imbalanced-learn is in, the placeholders are gone, and a later import
of either module gets the real one. Should the shim ever need more of them at import time than
a function to call later, the import is done again the ordinary way.
"""

from __future__ import annotations

import importlib
import logging
import sys
import threading
import types
from collections.abc import Callable
from typing import Any

#: scikit-learn's test utilities that imbalanced-learn's sklearn_compat imports.
TEST_UTILITIES = ("sklearn.utils._test_common.instance_generator", "sklearn.utils.estimator_checks")
#: What the oracle imports of imbalanced-learn (its pipeline and the samplers a model may hold).
MODULES = ("imblearn.pipeline", "imblearn.over_sampling", "imblearn.under_sampling")

_lock = threading.Lock()
log = logging.getLogger(__name__)


class _Deferred(types.ModuleType):
    """A stand-in for module ``name``: each public name is a function that imports the real
    module on its first call and calls the real function."""

    def __getattr__(self, attr: str) -> Callable[..., Any]:
        if attr.startswith("__"):
            raise AttributeError(attr)
        module = self.__name__

        def deferred(*args: Any, **kwargs: Any) -> Any:
            real = importlib.import_module(module)
            if isinstance(real, _Deferred):  # called while imbalanced-learn is imported
                raise ImportError(f"{module}.{attr} was called while it is deferred")
            return getattr(real, attr)(*args, **kwargs)

        deferred.__name__ = deferred.__qualname__ = attr
        return deferred


def import_imbalanced_learn() -> None:
    """Import :data:`MODULES` with :data:`TEST_UTILITIES` deferred (see the module docstring)."""
    with _lock:
        if all(name in sys.modules for name in MODULES):
            return
        import sklearn.utils._test_common  # noqa: F401 - the stand-ins' package, a small one

        placed = [name for name in TEST_UTILITIES if name not in sys.modules]
        for name in placed:
            sys.modules[name] = _Deferred(name)
        try:
            for name in MODULES:
                importlib.import_module(name)
        except Exception as exc:  # the shim needed more than a function: the ordinary import
            log.warning(
                "imbalanced-learn is imported with scikit-learn's test utilities (deferring them "
                "failed: %s: %s)", type(exc).__name__, exc,
            )  # fmt: skip
            _remove(placed)
            for name in MODULES:
                importlib.import_module(name)
        finally:
            _remove(placed)


def _remove(placed: list[str]) -> None:
    for name in placed:
        if isinstance(sys.modules.get(name), _Deferred):
            del sys.modules[name]
