"""imbalanced-learn imported for a first load without scikit-learn's test utilities (issue 27,
item 7): its sklearn_compat shim gets functions that import them when first called, and the
real modules import as usual afterwards. Each case in a fresh Python process."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # fresh Python processes

HEAVY = (
    "pytest",
    "sklearn.utils.estimator_checks",
    "sklearn.utils._test_common.instance_generator",
)


def run(code: str) -> tuple[dict, str]:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.splitlines()[-1]), out.stderr


def test_the_test_utilities_wait_until_called() -> None:
    code = f"""
import json, sys
from oracle_service.surrogate_model.imports import import_imbalanced_learn
import_imbalanced_learn()
import imblearn.pipeline
before = [m for m in {HEAVY!r} if m in sys.modules]
from sklearn_compat import _sklearn_compat as compat
from sklearn.feature_selection import VarianceThreshold
marks = compat.parametrize_with_checks([VarianceThreshold()])  # imports the real module
import sklearn.utils.estimator_checks as checks
print(json.dumps({{
    "before": before,
    "after": "sklearn.utils.estimator_checks" in sys.modules,
    "real": type(checks) is type(sys) and checks.check_estimator.__module__ == checks.__name__,
    "marks": type(marks).__name__,
}}))
"""
    result, stderr = run(code)
    assert result["before"] == []
    assert result["after"] and result["real"] and result["marks"] == "MarkDecorator"
    assert "imported with scikit-learn's test utilities" not in stderr


def test_a_shim_that_needs_more_than_a_function_gets_the_ordinary_import() -> None:
    """imbalanced-learn subclasses sklearn.pipeline's Pipeline and calls its functions at
    import: deferred, its import fails, and the ordinary import follows."""
    code = """
import json, sys
from oracle_service.surrogate_model import imports as surrogate_imports
surrogate_imports.TEST_UTILITIES = (*surrogate_imports.TEST_UTILITIES, "sklearn.pipeline")
import sklearn.utils._test_common
deferred_before = "sklearn.pipeline" not in sys.modules
surrogate_imports.import_imbalanced_learn()
import imblearn.pipeline, sklearn.pipeline
print(json.dumps({
    "deferred_before": deferred_before,
    "subclass": issubclass(imblearn.pipeline.Pipeline, sklearn.pipeline.Pipeline),
    "left": [m for m in surrogate_imports.TEST_UTILITIES
             if type(sys.modules.get(m)).__name__ == "_Deferred"],
}))
"""
    result, stderr = run(code)
    assert result == {"deferred_before": True, "subclass": True, "left": []}
    assert "imported with scikit-learn's test utilities (deferring them failed: " in stderr
