"""How well a surrogate learns the prompt-reading teacher from N labels: the ceiling of the
agreement target, measured without the oracle.

States of mixed heuristic/random driving (the benchmark's bootstrap recipe,
``benchmarks.async_teacher.states.bootstrap_rows``) are labeled by the teacher in-process (the
same ``PromptTeacher`` decision the fake Claude gives, from the prompt the oracle would build); the
last ``--test`` of them are held out, and a surrogate (``surrogate.fit``, XGBoost on the scene
features, as the distiller fits) is fitted on the first N of the rest, for each N of ``--sizes``.
Labels are taken in order, not chosen by margin, so this is what random sampling gives::

    .venv/bin/python -m benchmarks.async_teacher.learnability [--sizes 300,1000,3000]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from benchmarks._util import publish


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--profile", default="assertive")
    parser.add_argument("--sizes", default="300,1000,3000", help="label counts, comma list")
    parser.add_argument("--test", type=int, default=1000, help="held-out states")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    sizes = sorted({int(n) for n in args.sizes.split(",")})
    if not sizes or sizes[0] < 10:
        parser.error(f"--sizes must be label counts of at least 10, got {args.sizes!r}")
    import pandas as pd

    from benchmarks.async_teacher.score import prompt_teacher, teacher_actions
    from benchmarks.async_teacher.states import bootstrap_rows
    from oracle_service.contract.schemas import ACTION_NAMES, Observation
    from oracle_service.domain.features import Batch
    from oracle_service.surrogate_model import load
    from surrogate.dataset import COLUMNS

    rows = bootstrap_rows(sizes[-1] + args.test, args.seed)
    truth = teacher_actions([r["observation"] for r in rows], prompt_teacher(args.profile))
    for row, action in zip(rows, truth, strict=True):
        row.update(action=action, label=ACTION_NAMES[action], source="claude", backend="claude")
    frame = pd.DataFrame(rows, columns=list(COLUMNS))
    test = frame.iloc[sizes[-1] :]
    observations = Batch.of([Observation.model_validate_json(o) for o in test["observation"]])
    work = Path(tempfile.mkdtemp(prefix="learnability-"))
    result: dict[str, Any] = {
        "profile": args.profile,
        "held_out": len(test),
        "teacher_classes": {
            ACTION_NAMES[k]: int(v) for k, v in frame["action"].value_counts().items()
        },
        "agreement_by_labels": {},
    }
    for n in sizes:
        data, model = work / f"labels-{n}.parquet", work / f"model-{n}.skops"
        frame.iloc[:n].to_parquet(data, index=False)
        subprocess.run(
            [sys.executable, "-m", "surrogate.fit", "--data", str(data), "--features", "scene",
             "--preprocessing", "scene", "--model", "xgb", "--tsne-rows", "0", "--out",
             str(model)],
            check=True, capture_output=True,
        )  # fmt: skip
        actions, _ = load(model).predict(observations)
        agreement = float((actions == test["action"].to_numpy()).mean())
        result["agreement_by_labels"][str(n)] = round(agreement, 3)
        print(f"  {n} labels: held-out agreement {agreement:.3f}", file=sys.stderr)
    publish(
        "async_teacher_learnability",
        result,
        "held-out agreement with the teacher by labels: "
        + ", ".join(f"{n}: {a:.3f}" for n, a in result["agreement_by_labels"].items()),
        args.json,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
