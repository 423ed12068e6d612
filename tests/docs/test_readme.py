"""The README: short, its links resolve, its headline results are RESULTS.md's, and every
path a page names exists."""

from __future__ import annotations

import re
from pathlib import Path

from docs_gen import ROOT, headline

README = ROOT / "README.md"
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
#: The repository's folders that a page may name a path in.
FOLDERS = ("oracle_service", "common", "trainer", "surrogate", "macbf", "fakes", "benchmarks",
           "tests", "scripts", "studies", "deploy", "docs", "docs_gen")  # fmt: skip


def test_the_readme_is_short() -> None:
    assert len(README.read_text().splitlines()) <= 150


def _anchors(markdown: str) -> set[str]:
    """The anchors of a Markdown page's headings as GitHub and MkDocs's toc make them (and the
    ``{ #id }`` ones it sets)."""
    found = set(re.findall(r"\{ #([\w-]+) \}", markdown))
    for title in re.findall(r"^#+ (.+?)(?: \{ #[\w-]+ \})?$", markdown, flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", title.lower()).strip().replace(" ", "-")
        found.add(slug)
    return found


def test_every_link_of_the_readme_resolves() -> None:
    """Relative links name a file or folder of the repository (and an anchor of it, if any);
    links to other sites are not fetched here."""
    links = LINK.findall(README.read_text())
    assert len(links) >= 10
    broken = []
    for link in links:
        if "://" in link:
            continue
        target, _, anchor = link.partition("#")
        path = ROOT / target if target else README
        if not path.exists():
            broken.append(link)
        elif anchor and path.suffix == ".md" and anchor not in _anchors(path.read_text()):
            broken.append(link)
    assert not broken, broken


def test_a_broken_link_is_found(tmp_path: Path) -> None:
    page = "[ok](docs/index.md) [gone](docs/nowhere.md) [anchor](docs/index.md#nowhere)"
    broken = [
        link for link in LINK.findall(page)
        if not (ROOT / link.partition("#")[0]).exists()
        or ("#" in link and link.partition("#")[2] not in _anchors(
            (ROOT / link.partition("#")[0]).read_text()))
    ]  # fmt: skip
    assert broken == ["docs/nowhere.md", "docs/index.md#nowhere"]


def test_the_headline_results_are_those_of_results_md() -> None:
    assert headline.current() is not None, "README.md lost its headline markers"
    assert headline.current() == headline.block(), "run python -m docs_gen (make docs)"
    answers = headline.answers()
    assert any(title.startswith("Q1") for title, _ in answers)


def test_a_changed_result_makes_the_headline_stale(tmp_path: Path) -> None:
    results = tmp_path / "RESULTS.md"
    results.write_text("# R\n\n## Q9: a question?\n\n**Yes, 42%.** More.\n\n## Notes\n\nplain\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{headline.BEGIN}\n{headline.END}\n\nrest\n")
    assert headline.write(readme, results) is True
    text = readme.read_text()
    assert "- **Q9: a question?** Yes, 42%." in text and "Notes" not in text
    assert text.endswith("rest\n")
    results.write_text(results.read_text().replace("42%", "43%"))
    assert headline.current(readme) != headline.block(results)


def test_every_path_a_page_names_exists() -> None:
    """A file or folder of the repository named in code (`trainer/overlap.py`) in the README
    or a page of docs/ exists: a module that moved is renamed in the docs too."""
    pattern = re.compile(rf"`((?:{'|'.join(FOLDERS)})/[\w./-]*)`")
    missing, named = [], 0
    for page in [README, *sorted((ROOT / "docs").rglob("*.md"))]:
        for path in pattern.findall(page.read_text()):
            named += 1
            if not (ROOT / path.rstrip("/.")).exists():
                missing.append(f"{page.relative_to(ROOT)}: {path}")
    assert named >= 30 and not missing, missing
