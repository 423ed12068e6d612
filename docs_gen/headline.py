"""The README's headline results, copied from RESULTS.md (their one source).

Each section of RESULTS.md that answers a question opens with its answer in bold. The README
shows those answers, one bullet per section, between two markers; ``python -m docs_gen``
writes them there and ``tests/docs`` fails when the copy differs from the source.
"""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

from docs_gen import ROOT

BEGIN = "<!-- headline:begin (written by `python -m docs_gen` from RESULTS.md: edit RESULTS.md) -->"
END = "<!-- headline:end -->"


def answers(results: Path = ROOT / "RESULTS.md") -> list[tuple[str, str]]:
    """(section title, its bold answer) of every section of ``results`` whose first paragraph
    opens in bold."""
    found = []
    for section in re.split(r"^## ", results.read_text(encoding="utf-8"), flags=re.M)[1:]:
        title, _, body = section.partition("\n")
        first = body.strip().split("\n\n", 1)[0]
        match = re.match(r"\*\*(.+?)\*\*", first, flags=re.S)
        if match:
            found.append((title.strip(), " ".join(match.group(1).split())))
    if not found:
        raise ValueError(f"{results} has no section that opens with its answer in bold")
    return found


def block(results: Path = ROOT / "RESULTS.md") -> str:
    lines = [BEGIN]
    for title, answer in answers(results):
        text = f"- **{title}** {answer.rstrip('.')}."
        lines += textwrap.wrap(text, width=100, subsequent_indent="  ", break_on_hyphens=False)
    return "\n".join([*lines, END])


def current(readme: Path = ROOT / "README.md") -> str | None:
    text = readme.read_text(encoding="utf-8")
    if BEGIN not in text or END not in text:
        return None
    return BEGIN + text.split(BEGIN, 1)[1].split(END, 1)[0] + END


def write(readme: Path = ROOT / "README.md", results: Path = ROOT / "RESULTS.md") -> bool:
    """Put the headline into ``readme`` between its markers; True when it changed."""
    text = readme.read_text(encoding="utf-8")
    old = current(readme)
    if old is None:
        raise ValueError(f"{readme} has no {BEGIN!r} ... {END!r} block to write into")
    new = block(results)
    if new == old:
        return False
    readme.write_text(text.replace(old, new), encoding="utf-8")
    return True
