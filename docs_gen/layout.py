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


def _assignment(name: str) -> ast.expr:
    tree = ast.parse(LAYERS.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == name for t in node.targets
        ):
            return node.value
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if node.target.id == name and node.value is not None:
                return node.value
    raise ValueError(f"{LAYERS} has no constant {name}")


def _constant(name: str) -> object:
    """The value of a module-level constant of tests/test_layers.py, read without importing
    it (the test module imports pytest and walks the tree at import)."""
    return ast.literal_eval(_assignment(name))


def packages() -> tuple[str, ...]:
    found = _constant("PACKAGES")
    if not isinstance(found, tuple):
        raise TypeError(
            f"tests/test_layers.py's PACKAGES must be a tuple, not {type(found).__name__}"
        )
    return found


def layering() -> str:
    """The table of ``ALLOWED``: each prefix, what its modules may use beyond their own package,
    and the comment the test gives it."""
    node = _assignment("ALLOWED")
    if not isinstance(node, ast.Dict):
        raise TypeError("tests/test_layers.py's ALLOWED must be a dict literal")
    source = LAYERS.read_text(encoding="utf-8").splitlines()
    lines = ["| modules | may use, of the project's packages | why |", "|---|---|---|"]
    for key, value in zip(node.keys, node.values, strict=True):
        if key is None:
            continue
        prefix = ast.literal_eval(key)
        allowed = sorted(ast.literal_eval(value)) if not isinstance(value, ast.Call) else []
        why: list[str] = []
        above = key.lineno - 2
        while above >= 0 and source[above].strip().startswith("#"):
            why.insert(0, source[above].strip().lstrip("#").strip())
            above -= 1
        trailing = source[key.lineno - 1].split("#", 1)
        if len(trailing) == 2 and not why:
            why = [trailing[1].strip()]
        shown = ", ".join(f"`{a}`" for a in allowed) or "none"
        lines.append(f"| `{prefix}` | {shown} | {cell(' '.join(why))} |")
    lines += [
        "",
        "A module may always use its own package; `tests/` may use anything and nothing uses "
        f"`tests/`. No import cycle between modules, and no module over "
        f"{_constant('MAX_LINES')} lines.",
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
