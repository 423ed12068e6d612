"""``benchmarks._checkouts``: the rounds taken in turn, the worker's side of the protocol (in
process), and a real worker per checkout (slow: a process each)."""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import pytest

from benchmarks import _checkouts
from tests.conftest import ROOT


def test_the_rounds_go_in_turn_in_an_order_that_alternates() -> None:
    called: list[str] = []

    def measure(name: str) -> str:
        called.append(name)
        return f"{name}{len(called)}"

    got = _checkouts.in_turn([lambda n=n: measure(n) for n in "abc"], rounds=4)
    assert called == list("abccbaabccba")
    assert got == [["a1", "a6", "a7", "a12"], ["b2", "b5", "b8", "b11"], ["c3", "c4", "c9", "c10"]]
    assert _checkouts.in_turn([lambda: 1], rounds=0) == [[]]


def test_a_worker_answers_each_measure_line_until_another_line(monkeypatch, capsys) -> None:
    import asyncio

    asked: list[int] = []

    async def measure(passes: int) -> dict[str, int]:
        asked.append(passes)
        return {"passes": passes}

    monkeypatch.setattr(sys, "stdin", io.StringIO("measure 3\nmeasure 1\nstop\nmeasure 9\n"))
    asyncio.run(_checkouts.serve(measure))
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"ready {ROOT / 'oracle_service'}"
    assert [json.loads(line) for line in lines[1:]] == [{"passes": 3}, {"passes": 1}]
    assert asked == [3, 1]


def test_cpu_time_is_taken_over_every_pass_per_unit() -> None:
    import asyncio

    passes = []

    async def one_pass() -> None:
        passes.append(sum(i * i for i in range(20_000)))  # some CPU to time

    spent = asyncio.run(_checkouts.cpu_us(one_pass, passes=3, units=4))
    assert len(passes) == 3 and spent > 0
    with pytest.raises(ValueError, match="passes and units must be at least 1, got 0 and 4"):
        asyncio.run(_checkouts.cpu_us(one_pass, passes=0, units=4))


def test_the_app_factory_is_this_checkouts() -> None:
    from oracle_service.http.app import create_app

    assert _checkouts.create_app() is create_app


WORKER = """\
import asyncio, sys
sys.path.insert(0, {benchmarks!r})
import _checkouts

async def measure(passes):
    return passes * 1.5

if sys.argv[1:] == ["--fail"]:
    sys.exit(3)
asyncio.run(_checkouts.serve(measure))
"""


@pytest.mark.slow  # a worker process per checkout
def test_workers_of_two_checkouts_measure_in_turn_and_end(tmp_path: Path, capsys) -> None:
    script = tmp_path / "worker.py"
    script.write_text(WORKER.format(benchmarks=str(ROOT / "benchmarks")))
    with _checkouts.started(script, [ROOT, ROOT], [], wait_s=30) as workers:
        got = _checkouts.in_turn([lambda w=w: w.measure(2) for w in workers], rounds=2)
        assert [w.package for w in workers] == [str(ROOT / "oracle_service")] * 2
    assert got == [[3.0, 3.0], [3.0, 3.0]]
    assert [w.process.returncode for w in workers] == [0, 0]  # stdin closed: they ended
    assert capsys.readouterr().err.count(f"{ROOT}: oracle_service from {ROOT}") == 2
    with pytest.raises(RuntimeError, match=f"the worker of {tmp_path} did not start \\(exit 3\\)"):
        _checkouts.start(script, tmp_path, ["--fail"])
