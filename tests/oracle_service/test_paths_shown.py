"""What the oracle's answers say of its disk: no absolute path (issue 27, item 6).

``GET /ready``, ``GET /backend`` and 507 bodies showed the cache directory's and the model
file's absolute paths to anyone with the API key. They name "the cache directory" and a model
file by its name; the log keeps the paths for the operator. (``surrogate_path`` in
``GET /backend`` is the path an admin set with ``PUT /backend``, read back by the distiller to
compare the served model: it is shown as it was given.)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient


def tiny_model(path: Path) -> Path:
    """A model file the oracle serves: a small decision tree over the raw features (a type
    surrogate.fit writes, so one the oracle trusts)."""
    from sklearn.tree import DecisionTreeClassifier

    from oracle_service.domain import features as F
    from oracle_service.surrogate_model import save

    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, len(F.FEATURE_NAMES["raw"])))
    model = DecisionTreeClassifier(max_depth=3, random_state=0).fit(X, np.arange(50) % 3)
    meta = {"feature_set": "raw", "classes": [1, 3, 4], "data_sha256": "sha256:00", "model": "lr"}
    return save(path, model, meta)


def _shown(client: TestClient) -> str:
    backend = client.get("/backend").json()
    backend.pop("surrogate_path")  # the admin's own input, read back by the distiller
    return json.dumps([client.get("/ready").json(), backend])


@pytest.mark.parametrize("model", ["served", "missing"])
def test_ready_and_backend_name_no_path(tmp_path: Path, model: str, app_client) -> None:
    path = tmp_path / "models" / "surrogate.skops"
    if model == "served":
        tiny_model(path)
    client = app_client(
        chain="cache,surrogate,claude,heuristic", surrogate_path=path, anthropic_api_key="sk-test"
    )
    shown = _shown(client)
    links = client.get("/backend").json()["links"]
    assert str(tmp_path) not in shown, shown
    assert "surrogate.skops" in links["surrogate"]["detail"]
    assert links["surrogate"]["available"] is (model == "served"), links["surrogate"]
    assert "cache directory" in links["cache"]["detail"], links["cache"]


def test_an_unusable_cache_directory_is_named_not_shown(tmp_path: Path, app_client) -> None:
    blocker = tmp_path / "blocker"
    blocker.write_text("a file where the cache directory should be")
    client = app_client(
        cache_dir=blocker / "cache", chain="cache,claude,heuristic", anthropic_api_key="sk-test"
    )
    shown = _shown(client)
    links = client.get("/ready").json()["links"]
    assert str(tmp_path) not in shown, shown
    assert links["cache"]["available"] is False and "cache directory" in links["cache"]["detail"]
    assert links["claude"]["available"] is False
    assert "budget ledger in the cache directory unusable" in links["claude"]["detail"]
