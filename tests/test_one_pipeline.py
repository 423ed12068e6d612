"""The asynchronous teacher's experiment is written once (issue 28, "written twice"), checked on
the source; ``tests/test_bench_async_decisions.py`` shows the benchmark decides as before.

What the review found, each a check here: ``benchmarks/async_teacher`` had its own ``Pacer``
(the study's is ``trainer.study.async_run.Pacer``), the tranche formula stood in three places,
``what_if`` re-implemented the queue's order as two heaps, ``heuristic_driver`` stepped its own
episode loop, the new benchmark imported the superseded ``benchmarks.llm_calls``, and the tests'
server helpers lived in ``benchmarks/_servers.py``. The check takes the tree's root, so that it
can be run on a checkout of the old code too: at abe5277 it finds the benchmark's Pacer,
``what_if``'s heaps, the driver's loop, ``llm_calls`` and its importers and ``tests/servers.py``.
The tranche formula's old copies were inline (in that Pacer and in ``what_if``), which only
a function named for it here would show; the decisions test holds the one formula's figures.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("common", "oracle_service", "trainer", "surrogate", "macbf", "fakes", "benchmarks")


def _trees(root: Path, folders: tuple[str, ...]) -> dict[str, ast.Module]:
    return {
        str(path.relative_to(root)): ast.parse(path.read_text(encoding="utf-8"))
        for folder in folders
        for path in sorted((root / folder).rglob("*.py"))
    }


def _imports(tree: ast.Module) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


def copies(root: Path) -> list[str]:
    """What the tree under ``root`` writes twice of the experiment, each said."""
    trees = _trees(root, PACKAGES)
    found = []
    for path, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and node.name == "Pacer":
                if path.startswith("benchmarks/"):
                    found.append(f"{path} defines its own Pacer (the study's: async_run.Pacer)")
            is_function = isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
            if is_function and "tranche" in node.name:
                if path != "trainer/study/asynchronous.py":
                    found.append(f"{path} writes a tranche formula ({node.name})")
        used = _imports(tree)
        if any(name.startswith("benchmarks.llm_calls") for name in used):
            found.append(f"{path} imports the retired benchmarks.llm_calls")
        if path.endswith("async_teacher/what_if.py") and "heapq" in used:
            found.append(f"{path} orders the queue with heaps of its own")
        if path == "benchmarks/heuristic_driver.py":
            steps = [
                n
                for n in ast.walk(tree)
                if isinstance(n, ast.Call)
                and isinstance(n.func, ast.Attribute)
                and n.func.attr == "step"
            ]
            if steps or "trainer.evaluation" not in {u.rsplit(".", 1)[0] for u in used} | used:
                found.append(f"{path} steps an episode loop of its own")
    if (root / "benchmarks" / "llm_calls").exists():
        found.append("benchmarks/llm_calls/ is still there")
    what_if = trees.get("benchmarks/async_teacher/what_if.py")
    if what_if is not None and "oracle_service.teacher.order.Backlog" not in _imports(what_if):
        found.append("benchmarks/async_teacher/what_if.py does not use the queue's own order")
    shared = [
        *sorted((root / "tests").glob("*.py")),
        *sorted((root / "tests/helpers").rglob("*.py")),
    ]
    for file in shared:  # the tests' shared code (a test may use what it tests)
        if file.name.startswith("test_"):
            continue
        path = str(file.relative_to(root))
        if any(
            name.split(".")[0] == "benchmarks" for name in _imports(ast.parse(file.read_text()))
        ):
            found.append(f"{path}: test infrastructure from benchmarks/")
    return sorted(found)


def test_the_experiment_is_written_once() -> None:
    assert copies(ROOT) == []


def test_each_copy_is_found(tmp_path: Path) -> None:
    """The old shapes, in a synthetic tree."""
    files = {
        "benchmarks/async_teacher/phases.py": "class Pacer:\n    pass\n",
        "benchmarks/async_teacher/what_if.py": "import heapq\n\ndef tranche(n):\n    return n\n",
        "benchmarks/heuristic_driver.py": "def run_episode(env):\n    env.step(1)\n",
        "benchmarks/llm_calls/__init__.py": "",
        "benchmarks/async_teacher/proxy.py": "from benchmarks.llm_calls import run\n",
        "tests/servers.py": "from benchmarks._servers import RedisServer\n",
        "tests/test_bench_x.py": "from benchmarks import heuristic_driver\n",  # its own test
        "tests/helpers/servers.py": "from benchmarks._servers import Balancer\n",
        "trainer/study/asynchronous.py": "def tranche_limit(n):\n    return n\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert copies(tmp_path) == [
        "benchmarks/async_teacher/phases.py defines its own Pacer (the study's: async_run.Pacer)",
        "benchmarks/async_teacher/proxy.py imports the retired benchmarks.llm_calls",
        "benchmarks/async_teacher/what_if.py does not use the queue's own order",
        "benchmarks/async_teacher/what_if.py orders the queue with heaps of its own",
        "benchmarks/async_teacher/what_if.py writes a tranche formula (tranche)",
        "benchmarks/heuristic_driver.py steps an episode loop of its own",
        "benchmarks/llm_calls/ is still there",
        "tests/helpers/servers.py: test infrastructure from benchmarks/",
        "tests/servers.py: test infrastructure from benchmarks/",
    ]
