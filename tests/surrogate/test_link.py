"""The surrogate link in the answer chain: gating by threshold, envs it does not cover, batches."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from oracle_service.cache import AnswerCache
from oracle_service.contract.schemas import Observation
from oracle_service.domain.chain import AnswerChain, ChainConfig
from oracle_service.errors import ModelRefused
from oracle_service.http.composition import build_links
from oracle_service.metrics import Metrics
from oracle_service.settings import Settings
from oracle_service.surrogate_model import load

pytestmark = pytest.mark.anyio


def chain_with(
    tmp_path: Path, model_file: Path | None, chain: str, threshold: float
) -> AnswerChain:
    settings = Settings(cache_dir=tmp_path / "cache", surrogate_path=model_file)
    cache = AnswerCache(settings.cache_dir)
    links = build_links(settings, cache)
    config = ChainConfig(tuple(chain.split(",")), surrogate_min_confidence=threshold)
    return AnswerChain(links, config, Metrics(), cache=cache)


def observations(frame: pd.DataFrame, n: int = 120) -> list[Observation]:
    return [Observation.model_validate_json(o) for o in frame["observation"][:n]]


@pytest.mark.parametrize("threshold", [0.0, 0.6, 0.9, 1.0])
async def test_answers_only_at_or_above_the_threshold(
    tmp_path: Path, model_file: Path, labeled_frame: pd.DataFrame, threshold: float
) -> None:
    chain = chain_with(tmp_path, model_file, "surrogate,heuristic", threshold)
    items = observations(labeled_frame)
    from oracle_service.domain.features import Batch

    _, confidence = load(model_file).predict(Batch.of(items))
    answers = await chain.recommend_many(items)
    expected = ["surrogate" if c >= threshold else "heuristic" for c in confidence]
    assert [a.source for a in answers] == expected
    for answer, c in zip(answers, confidence, strict=True):
        if answer.source == "surrogate":
            assert answer.confidence == pytest.approx(c) and answer.confidence >= threshold
    # Passing for low confidence is not a fault: the teacher's answer is no fallback.
    assert not any(a.fallback for a in answers)
    if threshold == 0.0:
        assert expected.count("surrogate") == len(items)


async def test_a_batch_equals_its_items_alone(
    tmp_path: Path, model_file: Path, labeled_frame: pd.DataFrame
) -> None:
    items = observations(labeled_frame, 60)
    batched = chain_with(tmp_path / "a", model_file, "cache,surrogate,heuristic", 0.8)
    single = chain_with(tmp_path / "b", model_file, "cache,surrogate,heuristic", 0.8)
    together = await batched.recommend_many(items)
    alone = [await single.recommend(o) for o in items]
    assert {a.source for a in together} == {"surrogate", "heuristic"}
    assert [(a.action, a.source, a.prompt_id) for a in together] == [
        (a.action, a.source, a.prompt_id) for a in alone
    ]


async def test_a_low_confidence_guess_answers_when_every_later_link_passes(
    tmp_path: Path, model_file: Path, labeled_frame: pd.DataFrame
) -> None:
    """``claude`` has no key here, so it passes on everything: the surrogate's own guess answers
    the items below the threshold, flagged ``fallback``, alone and in a batch; a chain without
    the surrogate still fails them."""
    from oracle_service.domain.features import Batch
    from oracle_service.errors import BackendUnavailable

    items = observations(labeled_frame, 80)
    actions, confidence = load(model_file).predict(Batch.of(items))
    threshold = float(sorted(confidence)[len(items) // 2])  # about half are unsure
    chain = chain_with(tmp_path, model_file, "cache,surrogate,claude", threshold)
    together = await chain.recommend_many(items)
    alone = [await chain.recommend(o) for o in items]
    for answers in (together, alone):
        assert [a.source for a in answers] == ["surrogate"] * len(items)
        assert [a.action for a in answers] == actions.tolist()
        assert [a.fallback for a in answers] == [bool(c < threshold) for c in confidence]
    assert any(a.fallback for a in together) and not all(a.fallback for a in together)
    # Guesses are not the teacher's: nothing was cached for the LLM to be shadowed by.
    assert chain.cache is not None
    await chain.cache.flush()
    assert chain.cache._store is not None and await chain.cache._store.count() == 0
    without = chain_with(tmp_path / "2", model_file, "cache,claude", threshold)
    with pytest.raises(BackendUnavailable, match="claude"):
        await without.recommend(items[0])


async def test_passes_on_the_roundabout_and_without_a_model(
    tmp_path: Path, model_file: Path
) -> None:
    chain = chain_with(tmp_path, model_file, "surrogate,heuristic", 0.0)
    roundabout = Observation.model_validate(
        {"env": "roundabout", "kinematics": [[1, 2, 50, 0, -8]], "ego_lane": 0,
         "vehicle_lanes": [0], "lanes_count": 2}
    )  # fmt: skip
    (answer,) = await chain.recommend_many([roundabout])
    assert answer.source == "heuristic" and not answer.fallback
    bare = chain_with(tmp_path / "2", None, "surrogate,heuristic", 0.0)
    status = bare.links["surrogate"].status()
    assert not status.available and "ORACLE_SURROGATE_PATH" in status.detail
    highway = Observation.model_validate({"env": "highway", "kinematics": [[1, 0, 4, 25, 0]]})
    assert (await bare.recommend(highway)).source == "heuristic"


async def test_a_refused_file_at_start_leaves_the_link_unavailable(tmp_path: Path) -> None:
    bad = tmp_path / "bad.skops"
    bad.write_text("not a model")
    chain = chain_with(tmp_path, bad, "surrogate,heuristic", 0.0)
    status = chain.links["surrogate"].status()
    assert not status.available and "could not be loaded" in status.detail
    link = chain.links["surrogate"]
    with pytest.raises(ModelRefused):
        link.load(tmp_path / "missing.skops")  # type: ignore[attr-defined]


@pytest.mark.slow  # a fresh Python process
def test_the_service_alone_imports_no_numpy(tmp_path: Path) -> None:
    import subprocess
    import sys

    code = (
        "import sys; from oracle_service.http.app import create_app; create_app(); "
        "print(json.dumps(sorted(m for m in ('numpy', 'sklearn', 'xgboost') if m in sys.modules)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", "import json; " + code], capture_output=True, text=True, check=True
    )
    assert json.loads(out.stdout) == []


@pytest.mark.slow  # a fresh Python process
def test_a_chain_naming_the_surrogate_imports_its_libraries_at_start(tmp_path: Path) -> None:
    """Before any request: later, on a thread beside a busy event loop, the import would wait
    for the GIL at each of its file-system calls (minutes)."""
    import subprocess
    import sys

    code = (
        "import json, sys; from fastapi.testclient import TestClient\n"
        "from oracle_service.http.app import create_app\n"
        "from oracle_service.settings import Settings\n"
        f"s = Settings(chain='cache,surrogate,heuristic', cache_dir={str(tmp_path / 'c')!r})\n"
        "with TestClient(create_app(s)) as c:\n"
        "    before = 'skops.io' in sys.modules and 'sklearn' in sys.modules\n"
        "print(json.dumps(before))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.splitlines()[-1]) is True


def test_put_backend_imports_the_libraries_on_the_event_loop_and_loads_on_a_thread(
    tmp_path: Path, model_file: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import asyncio
    import threading

    from oracle_service.links import surrogate
    from tests.helpers.app import sync_app

    seen: dict[str, object] = {}
    real_import, real_load = surrogate.import_libraries, surrogate.SurrogateLink.load

    def recording_import() -> float:
        try:
            asyncio.get_running_loop()
            seen["import"] = "loop"
        except RuntimeError:
            seen["import"] = "no loop"
        seen["import_thread"] = threading.get_ident()
        return real_import()

    def recording_load(self, path):  # type: ignore[no-untyped-def]
        seen["load_thread"] = threading.get_ident()
        return real_load(self, path)

    monkeypatch.setattr(surrogate, "import_libraries", recording_import)
    monkeypatch.setattr(surrogate.SurrogateLink, "load", recording_load)
    settings = {"chain": "cache,heuristic", "cache_dir": tmp_path / "c", "admin_key": "k"}
    with sync_app(tmp_path, **settings) as client:
        put = {"chain": ["surrogate", "heuristic"], "surrogate_path": str(model_file)}
        r = client.put("/backend", json=put, headers={"X-Admin-Key": "k"})
    assert r.status_code == 200, r.text
    assert r.json()["links"]["surrogate"]["available"] is True
    assert seen["import"] == "loop" and seen["import_thread"] != seen["load_thread"]


def test_a_library_that_fails_to_import_is_logged_and_not_tried_again(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from oracle_service.links import surrogate

    asked: list[str] = []

    def broken(name: str) -> None:
        asked.append(name)
        raise OSError(f"{name}: libxgboost.so not found")

    from oracle_service.surrogate_model import trusted_types

    first = sorted({t.rsplit(".", 1)[0] for t in trusted_types()})[0]
    monkeypatch.setattr(surrogate, "_tried", False)  # a new process
    monkeypatch.setattr(surrogate.importlib, "import_module", broken)
    with caplog.at_level("WARNING"):
        assert surrogate.import_libraries() == 0.0
    assert asked == [first]
    assert f"could not all be imported: {first}: libxgboost.so not found" in caplog.text
    assert surrogate.import_libraries() == 0.0  # a later PUT /backend: not tried again
    assert asked == [first]
