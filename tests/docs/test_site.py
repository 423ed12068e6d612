"""The documentation site builds with ``mkdocs build --strict``: a broken link or anchor, or a
page left out of the navigation, fails the suite (as ``make docs`` fails)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from docs_gen import ROOT

MKDOCS = Path(sys.executable).with_name("mkdocs")
pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def build(config: Path, site: Path) -> subprocess.CompletedProcess[str]:
    if not MKDOCS.exists():
        pytest.fail(f"{MKDOCS} is missing: the docs extra is not installed (make test installs it)")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run(
        [str(MKDOCS), "build", "--strict", "--config-file", str(config), "--site-dir", str(site)],
        capture_output=True, text=True, env=env, timeout=540, check=False,
    )  # fmt: skip


def nav_pages(nav: list) -> list[str]:
    pages: list[str] = []
    for entry in nav:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        pages += nav_pages(value) if isinstance(value, list) else [value]
    return pages


def test_the_site_builds_strict_and_every_page_is_in_it(tmp_path: Path) -> None:
    done = build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert done.returncode == 0, done.stdout + done.stderr
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    for page in nav_pages(config["nav"]):
        built = tmp_path / "site" / ("" if page == "index.md" else page.removesuffix(".md"))
        assert (built / "index.html").is_file(), page
    # The generated references and the included root pages are there with their content.
    http = (tmp_path / "site" / "reference" / "http" / "index.html").read_text()
    assert "/recommend/batch" in http
    results = (tmp_path / "site" / "results" / "index.html").read_text()
    assert "Q1: does oracle shaping make a better driver?" in results
    for figure in ("thesis-highway-learning.png", "async_teacher-highway-dilu.png"):
        assert (tmp_path / "site" / "results" / "figures" / figure).is_file()
    # The benchmarks' earlier runs, as written at the time (benchmarks/NOTEBOOK.md, by hand).
    notebook = (tmp_path / "site" / "benchmarks-notebook" / "index.html").read_text()
    assert "Before <code>trainer.overlap</code> (2026-12-14)" in notebook


def test_a_broken_link_or_a_page_outside_the_navigation_fails_the_build(tmp_path: Path) -> None:
    work = tmp_path / "copy"
    shutil.copytree(ROOT / "docs", work / "docs")
    (work / "docs" / "guides" / "oracle.md").write_text(
        (ROOT / "docs" / "guides" / "oracle.md").read_text() + "\n[gone](no-such-page.md)\n"
    )
    (work / "docs" / "orphan.md").write_text("# Not in the navigation\n")
    config = (
        (ROOT / "mkdocs.yml")
        .read_text()
        .replace("docs_gen/hooks.py", str(ROOT / "docs_gen" / "hooks.py"))
    )
    (work / "mkdocs.yml").write_text(config)
    done = build(work / "mkdocs.yml", tmp_path / "site")
    assert done.returncode != 0
    assert "no-such-page.md" in done.stderr and "orphan.md" in done.stderr
