"""Loading a model file never runs its content (issue 13, A1), over real HTTP.

Each crafted file would create a marker file if its content ran: a pickle and a joblib dump
whose unpickling calls ``exec``, and a skops archive holding an object of a type the oracle
does not trust, whose construction writes the marker. The oracle refuses each (``PUT
/backend`` 422, and at start through ``ORACLE_SURROGATE_PATH``, while the rest of the chain
serves), the marker never appears, and no refusal quotes the file.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import httpx
import joblib
import pytest
import skops.io as sio

pytestmark = pytest.mark.integration
ADMIN = {"X-Admin-Key": "admin-secret"}
TOKEN = "FILE-BYTES-5c1e9a"  # written into every crafted file; must never come back
OBSERVATION = {"env": "highway", "kinematics": [[1, 0, 4, 25, 0]]}


class RunsOnUnpickle:
    """Unpickling this calls ``exec`` on code that writes ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Callable[..., object], tuple[str]]:
        return exec, (f"open({str(self.marker)!r}, 'w').write({TOKEN!r})",)


class RunsOnBuild:
    """Building this from its state (as a loader that trusts it would) writes the marker."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)
        self.token = TOKEN

    def __setstate__(self, state: dict[str, str]) -> None:
        Path(state["marker"]).write_text(state["token"])


def crafted_pickle(folder: Path, marker: Path) -> Path:
    path = folder / "model.skops"  # the name does not make it one
    path.write_bytes(pickle.dumps({"format": 2, "pipeline": RunsOnUnpickle(marker)}))
    return path


def crafted_joblib(folder: Path, marker: Path) -> Path:
    path = folder / "model.joblib"
    joblib.dump({"format": 1, "pipeline": RunsOnUnpickle(marker), "meta": {}}, path)
    return path


def crafted_skops(folder: Path, marker: Path) -> Path:
    path = folder / "untrusted.skops"
    sio.dump({"format": 2, "pipeline": RunsOnBuild(marker), "meta": TOKEN}, path)
    return path


CRAFTED = [crafted_pickle, crafted_joblib, crafted_skops]


def quotes_the_file(text: str) -> bool:
    return (
        any(word in text for word in (TOKEN, "RunsOn", "exec", "open(")) or not text.isprintable()
    )


@pytest.mark.slow  # Python processes that unpickle
def test_the_crafted_files_run_code_when_unpickled(tmp_path: Path) -> None:
    """The test's premise: an unpickler (or a loader trusting the type) does run them."""
    marker = tmp_path / "ran"
    for make in (crafted_pickle, crafted_joblib):
        path = make(tmp_path, marker)
        code = f"import joblib; joblib.load({str(path)!r})"
        subprocess.run([sys.executable, "-c", code], check=False, capture_output=True)
        assert marker.read_text() == TOKEN, make.__name__
        marker.unlink()
    path = crafted_skops(tmp_path, marker)
    sio.load(path, trusted=sio.get_untrusted_types(file=path))
    assert marker.read_text() == TOKEN


@pytest.mark.parametrize("make", CRAFTED)
def test_put_backend_refuses_without_running_it(oracle_server, tmp_path: Path, make) -> None:
    marker = tmp_path / "ran"
    path = make(tmp_path, marker)
    server = oracle_server(
        ORACLE_CHAIN="cache,surrogate,heuristic", ORACLE_ADMIN_KEY="admin-secret"
    )
    put = {"chain": ["surrogate", "heuristic"], "surrogate_path": str(path)}
    refused = httpx.put(server.url + "/backend", json=put, headers=ADMIN, timeout=30)
    assert refused.status_code == 422, refused.text
    detail = refused.json()["detail"]
    assert "could not be loaded as a surrogate model" in detail
    assert not quotes_the_file(detail), detail
    state = httpx.get(server.url + "/backend").json()
    link = state["links"]["surrogate"]
    assert link["available"] is False and "could not be loaded" in link["detail"]
    assert not quotes_the_file(link["detail"]), link["detail"]
    assert not marker.exists()


@pytest.mark.parametrize("make", CRAFTED)
def test_refused_at_start_and_the_chain_serves(oracle_server, tmp_path: Path, make) -> None:
    marker = tmp_path / "ran"
    path = make(tmp_path, marker)
    server = oracle_server(
        ORACLE_CHAIN="cache,surrogate,heuristic", ORACLE_SURROGATE_PATH=str(path)
    )
    answer = httpx.post(server.url + "/recommend", json=OBSERVATION)
    assert answer.status_code == 200 and answer.json()["source"] == "heuristic"
    link = httpx.get(server.url + "/backend").json()["links"]["surrogate"]
    assert link["available"] is False and "could not be loaded" in link["detail"]
    assert not quotes_the_file(link["detail"]), link["detail"]
    assert not marker.exists()


def test_old_files_are_told_how_to_convert(tmp_path: Path) -> None:
    from oracle_service.errors import ModelRefused
    from oracle_service.surrogate_model import load

    with pytest.raises(ModelRefused, match=r"never unpickled.*python -m surrogate\.convert"):
        load(crafted_joblib(tmp_path, tmp_path / "ran"))
    assert not (tmp_path / "ran").exists()
