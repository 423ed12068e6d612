"""MkDocs hooks (mkdocs.yml ``hooks:``): the generated references and the included pages.

``on_files`` adds, as files of the build that exist nowhere on disk:

* ``reference/http.md``, ``reference/settings.md``, ``reference/commands.md`` and
  ``reference/make.md``, written from the code at this build (:mod:`docs_gen.http`,
  :mod:`docs_gen.settings`, :mod:`docs_gen.commands`, :mod:`docs_gen.make`);
* the pages of :mod:`docs_gen.included` (RESULTS.md, BENCHMARKS.md, the benchmarks' history
  and notebook) and the repository files they link to.

``on_page_markdown`` fills the design page's generated parts (:mod:`docs_gen.layout`).

So ``mkdocs build`` and ``mkdocs serve`` need nothing generated beforehand, and a route, a
setting or a flag added to the code is on the site at the next build.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


def _importable() -> None:
    """The project's packages importable: mkdocs loads this file by path, and puts sys.path
    back as it was once it has, while the generators import the project as they run."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))


_importable()

from mkdocs.structure.files import File, Files  # noqa: E402

from docs_gen import commands, http, included, layout, make, settings  # noqa: E402

REFERENCES = {
    "reference/http.md": http.page,
    "reference/settings.md": settings.page,
    "reference/commands.md": commands.page,
    "reference/make.md": make.page,
}


def on_files(files: Files, config: Any) -> Files:
    _importable()
    for path, write in REFERENCES.items():
        files.append(File.generated(config, path, content=write()))
    for item in included.included():
        if item.content is not None:
            files.append(File.generated(config, item.site_path, content=item.content))
        else:
            files.append(File.generated(config, item.site_path, abs_src_path=str(item.source)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    """The design page's generated parts (docs_gen.layout): the layering and the modules."""
    _importable()
    if any(mark in markdown for mark in layout.MARKS):
        return layout.fill(markdown)
    return markdown
