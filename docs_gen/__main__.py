"""``python -m docs_gen [--check]``: write the README's headline results from RESULTS.md (with
``--check``: only say whether they differ, exit 1 if so). ``make docs`` runs it before
``mkdocs build --strict``, whose hooks generate the rest (docs_gen/hooks.py)."""

from __future__ import annotations

import argparse
import sys

from docs_gen import headline


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m docs_gen", description=__doc__)
    parser.add_argument(
        "--check", action="store_true", help="change nothing; exit 1 when the README is stale"
    )
    args = parser.parse_args(argv)
    try:
        if args.check:
            stale = headline.current() != headline.block()
            print("README.md's headline differs from RESULTS.md" if stale else "up to date")
            return 1 if stale else 0
        changed = headline.write()
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("README.md: headline written from RESULTS.md" if changed else "README.md: up to date")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
