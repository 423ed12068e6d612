"""A start nonce held alive by a lock: alive while its process runs, dead however it ends."""

from __future__ import annotations

import subprocess
import sys

import pytest

from oracle_service.budget.owner import Owner
from tests.conftest import ROOT


def test_alive_until_closed_and_told_apart_in_one_process(tmp_path):
    me, other = Owner(tmp_path), Owner(tmp_path)
    assert me.nonce != other.nonce
    assert me.alive(me.nonce) and me.alive(other.nonce) and other.alive(me.nonce)
    other.close()
    assert not me.alive(other.nonce)
    assert not me.alive("../../etc/passwd") and not me.alive("0" * 32)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{me.nonce}.lock"]
    me.close()


@pytest.mark.slow  # a Python process
def test_a_killed_process_is_dead_and_its_file_is_swept(tmp_path):
    code = (
        "import os, sys\n"
        "from oracle_service.budget.owner import Owner\n"
        f"print(Owner({str(tmp_path)!r}).nonce, flush=True)\n"
        "os.kill(os.getpid(), 9)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == -9
    dead = done.stdout.strip()
    me = Owner(tmp_path)
    assert (tmp_path / f"{dead}.lock").exists() and not me.alive(dead)
    assert me.sweep() == 1 and not (tmp_path / f"{dead}.lock").exists()
    assert me.alive(me.nonce)
    me.close()
