"""Pages whose source stays outside docs/: RESULTS.md and BENCHMARKS.md at the root (the
studies and the benchmarks write them), the benchmarks' history (generated) and notebook (the
earlier runs' accounts, by hand), and what they link to.

A page keeps its source's relative links: it is placed at the source's own path relative to
the root (one level down, docs/ mirrors the repository), and every repository file it links to
(a figure, a report) is added to the site at its repository path too, so the links resolve
in the site as they do on the repository's web view.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from docs_gen import ROOT

#: The site's path of each included page and its source in the repository.
PAGES = {
    "results.md": "RESULTS.md",
    "benchmarks.md": "BENCHMARKS.md",
    "benchmarks-history.md": "benchmarks/HISTORY.md",
    "benchmarks-notebook.md": "benchmarks/NOTEBOOK.md",
}
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


@dataclass(frozen=True)
class Included:
    site_path: str  # where the site has it (a page: .md)
    source: Path  # the repository file
    content: str | None  # a page's text; None for a file copied as it is


def _targets(text: str, base: str) -> list[str]:
    """Repository paths (relative to the root) of the relative links of ``text``, whose page
    sits in the repository folder ``base``."""
    found = []
    for target in _LINK.findall(text):
        target = target.split("#", 1)[0]
        if not target or "://" in target or target.startswith(("/", "mailto:")):
            continue
        path = (Path(base) / target).as_posix()
        parts: list[str] = []
        for part in path.split("/"):
            if part == "..":
                if not parts:
                    break
                parts.pop()
            elif part not in ("", "."):
                parts.append(part)
        else:
            found.append("/".join(parts))
    return found


def included() -> list[Included]:
    """The included pages, then every repository file they link to (transitively for pages),
    each at the path the site has it."""
    out: list[Included] = []
    seen: set[str] = set()
    todo: list[tuple[str, str]] = []  # (site path, repository path)
    for site, source in PAGES.items():
        if (ROOT / source).is_file():
            todo.append((site, source))
    while todo:
        site, source = todo.pop(0)
        if site in seen:
            continue
        seen.add(site)
        path = ROOT / source
        if not path.suffix == ".md":
            out.append(Included(site, path, None))
            continue
        text = path.read_text(encoding="utf-8")
        out.append(Included(site, path, text))
        page_dir = str(Path(source).parent)
        site_dir = str(Path(site).parent)
        for target in _targets(text, page_dir):
            if not (ROOT / target).is_file():
                continue  # a broken link: the strict build says so
            try:
                relative = Path(target).relative_to(page_dir) if page_dir != "." else Path(target)
            except ValueError:  # above its page's folder: outside what the site mirrors
                continue
            todo.append(((Path(site_dir) / relative).as_posix(), target))
    return out
