"""The estimators a model file may hold are the oracle's own list (issue 27, item 7).

skops's default list of trusted types holds every scikit-learn estimator, and building it
imports every scikit-learn module (and PyTorch, where installed): most of a model's first load.
The oracle trusts the estimators ``surrogate.fit`` writes and imports skops without that list:
a first load imports no estimator module it does not need, and a file holding a scikit-learn
estimator outside the list is refused, over HTTP and in a process that imported skops first.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

pytestmark = [
    pytest.mark.slow,
    pytest.mark.integration,
]  # fresh Python processes and an oracle process
ADMIN = {"X-Admin-Key": "admin-secret"}
#: Modules only skops's list of every estimator imports (and PyTorch, through scikit-learn's
#: array-API shims, where it is installed), and scikit-learn's test utilities (and pytest) that
#: imbalanced-learn's shim imports (oracle_service.surrogate_model.imports defers them).
UNNEEDED = (
    "sklearn.kernel_ridge", "sklearn.gaussian_process", "torch",
    "pytest", "sklearn.utils.estimator_checks",
)  # fmt: skip


def run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return out.stdout.splitlines()[-1]


def test_a_first_load_imports_no_estimator_it_does_not_trust(model_file: Path) -> None:
    code = (
        "import json, sys\n"
        "from oracle_service.surrogate_model import load\n"
        f"model = load({str(model_file)!r})\n"
        f"print(json.dumps([m for m in {UNNEEDED!r} if m in sys.modules]))\n"
    )
    assert json.loads(run(code)) == []


@pytest.fixture
def foreign_model(model_file: Path, tmp_path: Path) -> Path:
    """A model file whose pipeline holds a scikit-learn estimator that ``surrogate.fit`` never
    writes (a logistic regression), its metadata otherwise that of a served model."""
    import skops.io as sio
    from sklearn.linear_model import LogisticRegression

    from oracle_service.surrogate_model import trusted_types

    payload = sio.load(model_file, trusted=list(trusted_types()))
    meta = json.loads(payload["meta"])
    width = len(meta["feature_names"])
    rng = np.random.default_rng(0)
    regression = LogisticRegression().fit(
        rng.normal(size=(60, width)), rng.integers(0, len(meta["classes"]), 60)
    )
    path = tmp_path / "foreign.skops"
    sio.dump({"format": 2, "pipeline": regression, "meta": payload["meta"]}, path)
    return path


def test_an_estimator_outside_the_list_is_refused(oracle_server, foreign_model: Path) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic", ORACLE_ADMIN_KEY="admin-secret")
    put = {"chain": ["surrogate", "heuristic"], "surrogate_path": str(foreign_model)}
    refused = httpx.put(server.url + "/backend", json=put, headers=ADMIN, timeout=30)
    assert refused.status_code == 422, refused.text
    assert "holds object types outside those a model written by" in refused.json()["detail"]


def test_refused_too_where_skops_was_imported_first(foreign_model: Path) -> None:
    """skops's full list of estimators is then built, and the oracle's own check refuses."""
    code = (
        "import skops.io\n"
        "from oracle_service.errors import ModelRefused\n"
        "from oracle_service.surrogate_model import load\n"
        "try:\n"
        f"    load({str(foreign_model)!r})\n"
        "except ModelRefused as exc:\n"
        "    print(exc)\n"
        "else:\n"
        "    print('loaded')\n"
    )
    assert "holds object types outside those a model written by" in run(code)
