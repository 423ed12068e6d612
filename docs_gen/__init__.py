"""The documentation site's generated parts (issue 29).

The references are written from the code each time the site is built, never by hand:

* :mod:`docs_gen.http`: the HTTP routes, from the app's OpenAPI schema (and the routes it leaves
  out of the schema);
* :mod:`docs_gen.settings`: the ``ORACLE_*`` settings, from ``Settings``'s fields;
* :mod:`docs_gen.commands`: every ``python -m`` command line, from its argparse parser (the
  dataclass CLIs' and the others').

:mod:`docs_gen.hooks` adds them to the MkDocs build, with the pages whose source stays at the
repository's root (RESULTS.md, BENCHMARKS.md). :mod:`docs_gen.headline` writes the README's
headline results from RESULTS.md (``python -m docs_gen``, run by ``make docs``).
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"


def cell(text: object) -> str:
    """``text`` fit for one cell of a Markdown table: one line, pipes escaped."""
    return " ".join(str(text).split()).replace("|", "\\|")
