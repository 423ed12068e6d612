"""``python -m surrogate.convert OLD NEW``: re-save a model file of format 1 (joblib) as skops.

The oracle refuses format-1 files, since loading one unpickles it and a crafted pickle runs
code. This command does unpickle ``OLD``: run it only on a file you trust (one you fitted
yourself), never on one that others could write. The pipeline and metadata are kept as they
were, library versions included, so the oracle's version check still applies to ``NEW``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from oracle_service import surrogate_model


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m surrogate.convert",
        description="Re-save a trusted joblib model file (format 1) in the skops format the "
        "oracle loads. Unpickles OLD: use it only on files you wrote yourself.",
    )
    p.add_argument("old", type=Path, help="the joblib model file (format 1)")
    p.add_argument(
        "new", type=Path, help=f"the skops model file to write (*{surrogate_model.SUFFIX})"
    )
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import joblib

    try:
        payload = joblib.load(args.old)
    except Exception as exc:  # unpickling errors come in every type
        print(f"error: {args.old} is not a joblib file: {type(exc).__name__}", file=sys.stderr)
        return 2
    if not isinstance(payload, dict) or payload.get("format") != 1:
        print(f"error: {args.old} is not a surrogate model file of format 1", file=sys.stderr)
        return 2
    try:
        path = surrogate_model.save(args.new, payload["pipeline"], dict(payload["meta"]))
    except (surrogate_model.ModelRefused, TypeError, KeyError) as exc:
        print(f"error: {args.old} cannot be converted: {exc}", file=sys.stderr)
        return 2
    print(f"converted {args.old} -> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
