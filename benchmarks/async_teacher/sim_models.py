"""The models of :mod:`benchmarks.async_teacher.what_if`'s simulation: the distiller's fit, a
model's answers and margins, and log labels as dataset rows."""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


class Fitter:
    """The distiller's fit (``surrogate.refit.fit_model``), its output in ``fits.log``."""

    def __init__(self, folder: Path, seed: int = 0, model: str = "xgb") -> None:
        self.folder, self.seed, self.model, self.count = folder, seed, model, 0
        folder.mkdir(parents=True, exist_ok=True)

    def __call__(self, rows: Any, refit: bool) -> Any:
        from oracle_service.surrogate_model import load
        from surrogate.refit import fit_model, write_merged

        self.count += 1
        out = self.folder / f"model-{self.count:04d}.skops"
        data = write_merged(rows, out)
        with (self.folder / "fits.log").open("a") as log, contextlib.redirect_stdout(log), \
                contextlib.redirect_stderr(log):  # fmt: skip
            code = fit_model(data, out, model=self.model, features="scene", seed=self.seed,
                             refit=refit)  # fmt: skip
        if code != 0:
            raise RuntimeError(f"the fit of {out} failed: see {self.folder / 'fits.log'}")
        model = load(out)
        out.unlink()
        data.unlink()
        return model


def predict(model: Any, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's top class and margin (top probability minus the second) per row."""
    proba = model.pipeline.predict_proba(X)
    classes = np.asarray(model.meta["classes"], dtype=np.int64)
    order = np.sort(proba, axis=1)
    margin = order[:, -1] - (order[:, -2] if proba.shape[1] > 1 else 0.0)
    return classes[np.argmax(proba, axis=1)], margin


def label_frame(observations: Sequence[str], actions: Sequence[int], source: str) -> Any:
    """Dataset rows (``surrogate.dataset``'s columns), each label its own group, as
    ``surrogate.refit.label_rows`` makes them of the log."""
    import pandas as pd

    from oracle_service.contract.schemas import ACTION_NAMES

    return pd.DataFrame({
        "episode": [-1 - i for i in range(len(actions))], "step": 0,
        "vehicles_density": float("nan"), "observation": list(observations),
        "action": [int(a) for a in actions], "label": [ACTION_NAMES[int(a)] for a in actions],
        "source": source, "backend": "distill",
    })  # fmt: skip
