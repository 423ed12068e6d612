"""The trainer's and MACBF's modules stay small: one concept each, none over about 400 lines."""

from __future__ import annotations

import pytest

from tests.conftest import ROOT

LIMIT = 410  # "about 400"


@pytest.mark.parametrize("package", ["trainer", "macbf"])
def test_no_module_is_over_about_400_lines(package):
    sizes = {
        str(path.relative_to(ROOT)): len(path.read_text().splitlines())
        for path in (ROOT / package).rglob("*.py")
    }
    assert {name: n for name, n in sizes.items() if n > LIMIT} == {}
