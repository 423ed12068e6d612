"""The benchmarks name the surrogate model files they write for the format fit writes (skops).

``surrogate.fit --out`` writes a skops archive; a benchmark that names it ``*.joblib`` tells
a reader it is a pickle, which the oracle refuses to load.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MODEL_NAME = re.compile(r"""["'][^"'\s]*(?:model|MODEL)[^"'\s]*\.(\w+)["']""")


def test_benchmarks_name_model_files_skops() -> None:
    found = {
        f"{path.relative_to(ROOT)}: {m.group(0)}": m.group(1)
        for path in sorted((ROOT / "benchmarks").rglob("*.py"))
        for m in MODEL_NAME.finditer(path.read_text())
    }
    assert found, "no model file name found in benchmarks/: the pattern no longer matches"
    # A .json named after a model is a marker or its metadata (the async benchmark's
    # first_model.json says the first round is done), never the model: no loader reads it as one.
    wrong = sorted(k for k, ext in found.items() if ext not in ("skops", "json"))
    assert wrong == [], f"model files not named .skops: {wrong}"
