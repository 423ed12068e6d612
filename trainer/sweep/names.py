"""A trial's name (``seed-0_shaping-oracle``): its run directory's and Tune's name for it.

Apart from :mod:`trainer.sweep.grid` because the Ray worker of every trial needs the name and
nothing else of the grid: the grid checks trials against ``trainer.train``, whose import brings
highway-env, gymnasium, pandas and matplotlib (about 1.5 s of CPU per worker).
"""

from __future__ import annotations

import re
from typing import Any


def slug(value: Any) -> str:
    """A grid value in a directory name: letters, digits and ``.,:+-`` kept."""
    return re.sub(r"[^A-Za-z0-9.,:+-]", "_", str(value)) or "_"


def trial_name(values: dict[str, Any]) -> str:
    """``seed-0_shaping-oracle``: the seed first, then the grid keys in sorted order."""
    keys = sorted(values, key=lambda k: (k != "seed", k))
    return "_".join(f"{slug(k.replace('_', '-'))}-{slug(values[k])}" for k in keys)
