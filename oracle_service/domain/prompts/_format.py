"""Number formatting shared by the prompt texts.

Every number a prompt shows goes through these functions, so that near-identical scenes give
byte-identical text (one prompt, one cache entry) and no float ``repr`` leaks into a prompt:

* distances to 1 m (``metres``),
* speeds to 0.5 m/s (``half``, ``signed_half``),
* times to 0.1 s (``tenth``). The highway prompt computes its times from the *rounded* gap and
  speeds (see ``highway._numbers``), so its text depends on the rounded distances and speeds
  only and the finer time step costs no cache sharing, while a 3 m gap at 28 m/s still reads
  "0.1 s" rather than "0.0 s",
* a time to collision beyond :data:`TTC_HORIZON` as "over 30 s", an infinite one as
  "not closing", an infinite time gap as "n/a (standing still)".

``round`` of a float returns an ``int``, so a value that rounds to zero prints as ``0`` or
``0.0``, never ``-0``. Exact ties round half to even (Python's ``round``), deterministically.
"""

from __future__ import annotations

import math

TTC_HORIZON = 30.0  # [s] a time to collision beyond this is printed as "over 30 s"


def metres(value: float) -> str:
    """``value`` rounded to the metre: ``12.4 -> "12"``, ``-0.3 -> "0"``."""
    return str(round(value))


def half(value: float) -> str:
    """``value`` rounded to 0.5 with one decimal: ``24.8 -> "25.0"``, ``-0.2 -> "0.0"``."""
    return f"{round(value * 2) / 2:.1f}"  # an int over 2, so zero is +0.0


def signed_half(value: float) -> str:
    """Like :func:`half` with an explicit sign: ``"+1.5"``, ``"-2.0"``, and ``"0.0"`` for zero."""
    n = round(value * 2)
    return "0.0" if n == 0 else f"{n / 2:+.1f}"


def tenth(value: float) -> str:
    """``value`` rounded to 0.1: ``0.577 -> "0.6"``, ``-0.04 -> "0.0"``."""
    return f"{round(value * 10) / 10:.1f}"


def time_gap(seconds: float) -> str:
    """A time headway; infinite when the vehicle behind stands still."""
    return "n/a (standing still)" if math.isinf(seconds) else f"{tenth(seconds)} s"


def ttc(seconds: float, short: bool = False) -> str:
    """A time to collision: ``"not closing"`` when infinite, capped at :data:`TTC_HORIZON`.

    Beyond the horizon a pair is no near threat; the cap keeps all such pairs in one text.
    """
    if math.isinf(seconds):
        return "not closing"
    if seconds > TTC_HORIZON:
        return (
            f"TTC over {TTC_HORIZON:.0f} s"
            if short
            else (f"closing slowly, time to collision over {TTC_HORIZON:.0f} s")
        )
    shown = tenth(seconds)
    return f"TTC {shown} s" if short else f"closing, time to collision {shown} s"
