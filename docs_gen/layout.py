"""The design page's generated parts: the packages' layering as ``tests/test_layers.py`` holds
it, and every module of each package with the first line of its docstring.

docs/design.md marks where they go (``<!-- generated: layering -->``, ``<!-- generated:
modules -->``); :mod:`docs_gen.hooks` puts them there at each build, so the page follows the
code as modules move.
"""

from __future__ import annotations

import ast
from pathlib import Path

from docs_gen import ROOT, cell

LAYERS = ROOT / "tests" / "test_layers.py"
MARKS = {"<!-- generated: layering -->", "<!-- generated: modules -->"}


def _constant(name: str) -> object:
    """The value of a module-level constant of tests/test_layers.py, read without importing
    it (the test module imports pytest and walks the tree at import)."""
    tree = ast.parse(LAYERS.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == name for t in node.targets
        ):
            return ast.literal_eval(node.value)
    raise ValueError(f"{LAYERS} has no constant {name}")


def packages() -> tuple[str, ...]:
    found = _constant("PACKAGES")
    assert isinstance(found, tuple)
    return found


def layering() -> str:
    allowed = _constant("ALLOWED")
    assert isinstance(allowed, dict)
    lines = ["| package | may import, of the project's packages |", "|---|---|"]
    for package in packages():
        mine = sorted(allowed.get(package, set()) - {package})
        lines.append(f"| `{package}` | {', '.join(f'`{p}`' for p in mine) or 'none'} |")
    lines += [
        "",
        f"No import cycle between modules, and no module over {_constant('MAX_LINES')} lines; "
        "`tests/` may import anything and nothing imports `tests/`.",
    ]
    return "\n".join(lines)


def _summary(path: Path) -> str:
    try:
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
    except SyntaxError:
        return ""
    return doc.split("\n\n")[0].replace("\n", " ")


def modules() -> str:
    lines: list[str] = []
    for package in packages():
        root = ROOT / package
        if not root.is_dir():
            continue
        lines += [f"### `{package}/`", "", _summary(root / "__init__.py") or "", ""]
        lines += ["| module | what it holds |", "|---|---|"]
        for path in sorted(root.rglob("*.py")):
            if "__pycache__" in path.parts or (path.name == "__init__.py" and path.parent == root):
                continue
            shown = path.relative_to(root).as_posix()
            if path.name == "__init__.py":
                shown = path.parent.relative_to(root).as_posix() + "/"
            lines.append(f"| `{shown}` | {cell(_summary(path))} |")
        lines.append("")
    return "\n".join(lines).rstrip()


def fill(markdown: str) -> str:
    """``markdown`` with its generated parts in place."""
    return markdown.replace("<!-- generated: layering -->", layering()).replace(
        "<!-- generated: modules -->", modules()
    )
