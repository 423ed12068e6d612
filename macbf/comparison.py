"""Is the learned policy itself safer than LQR? One row per (scenario, N) of an evaluation.

Issue 14 asks whether the MACBF policy *alone* (``macbf``, without the test-time refinement)
ever becomes safer than the nominal LQR controller, or whether all of the safety comes from the
refinement (``macbf+refine``). :func:`policy_vs_lqr` puts the three controllers of each
(scenario, N) of :func:`macbf.evaluate.evaluate`'s rows side by side, on the same seeds:

* ``policy_safer``: the policy's pooled safety ratio is strictly above LQR's;
* ``policy_minus_lqr``: the difference of the pooled safety ratios;
* ``episodes_policy_safer``: on how many of the seeds its episode was strictly safer (paired,
  since both ran the same scenarios), a check that the pooled difference is not one episode's;
* ``policy_safer_at_reach``: safer *and* reaching its goals as often as LQR, within
  :data:`REACH_TOLERANCE` (a controller that stands still is safe; safety bought with goals is
  not the same answer).

:func:`verdict` states the answer in one sentence, naming the cases where the policy is safer
but reaches fewer goals.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from macbf import tables

COLUMNS = (
    "scenario",
    "N",
    "episodes",
    "safety_lqr",
    "safety_policy",
    "safety_refine",
    "goal_reach_lqr",
    "goal_reach_policy",
    "goal_reach_refine",
    "policy_minus_lqr",
    "policy_safer",
    "episodes_policy_safer",
    "policy_safer_at_reach",
)
REACH_TOLERANCE = 0.01  # goal reach the policy may lose to LQR and still count as safer "at reach"
_SUFFIX = {"lqr": "lqr", "macbf": "policy", "macbf+refine": "refine"}


def policy_vs_lqr(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (scenario, N) that has both an ``lqr`` and a ``macbf`` row, in table order."""
    by_key: dict[tuple[str, int], dict[str, dict[str, Any]]] = {}
    for row in rows:
        by_key.setdefault((row["scenario"], int(row["N"])), {})[row["policy"]] = row
    out = []
    for (kind, n), found in by_key.items():
        if "lqr" not in found or "macbf" not in found:
            continue
        lqr, pol = found["lqr"], found["macbf"]
        item: dict[str, Any] = {"scenario": kind, "N": n, "episodes": int(lqr["episodes"])}
        for controller, suffix in _SUFFIX.items():
            got = found.get(controller)
            item[f"safety_{suffix}"] = None if got is None else float(got["safety_ratio"])
            item[f"goal_reach_{suffix}"] = None if got is None else float(got["goal_reach"])
        item["policy_minus_lqr"] = item["safety_policy"] - item["safety_lqr"]
        item["policy_safer"] = item["policy_minus_lqr"] > 0.0
        mine, theirs = pol.get("episode_safety", ()), lqr.get("episode_safety", ())
        paired = list(zip(mine, theirs, strict=True)) if mine and theirs else []
        wins = sum(p > q for p, q in paired)
        item["episodes_policy_safer"] = f"{wins}/{len(paired)}" if paired else None
        item["policy_safer_at_reach"] = item["policy_safer"] and (
            item["goal_reach_policy"] >= item["goal_reach_lqr"] - REACH_TOLERANCE
        )
        out.append(item)
    return out


def verdict(comparison: Sequence[dict[str, Any]]) -> str:
    """The answer in one sentence: where, if anywhere, the policy alone is safer than LQR."""
    if not comparison:
        return "No (scenario, N) has both an lqr and a macbf row: nothing to compare."
    safer = [c for c in comparison if c["policy_safer"]]
    if not safer:
        cases = ", ".join(sorted({c["scenario"] for c in comparison}))
        ns = ", ".join(str(n) for n in sorted({c["N"] for c in comparison}))
        return (
            f"The learned policy alone is never safer than LQR ({cases}; N = {ns}): "
            "what safety the controller gains comes from the test-time refinement."
        )

    def case(c: dict[str, Any]) -> str:
        text = f"{c['scenario']} N = {c['N']} ({c['safety_policy']:.4f} vs {c['safety_lqr']:.4f}"
        if c["episodes_policy_safer"]:
            text += f", {c['episodes_policy_safer']} episodes"
        if not c["policy_safer_at_reach"]:
            text += f"; but goal reach {c['goal_reach_policy']:.3f} vs {c['goal_reach_lqr']:.3f}"
        return text + ")"

    at_reach = sum(c["policy_safer_at_reach"] for c in safer)
    return (
        f"The learned policy alone is safer than LQR in {len(safer)} of {len(comparison)} "
        f"(scenario, N), {at_reach} of them at LQR's goal reach (within "
        f"{REACH_TOLERANCE:.2f}): {'; '.join(case(c) for c in safer)}; in the others it is not."
    )


def write(comparison: Sequence[dict[str, Any]], out_dir: Path) -> None:
    """``policy_vs_lqr.md`` (the verdict, then the table) and ``policy_vs_lqr.csv``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    text = verdict(comparison) + "\n\n" + tables.markdown(comparison, COLUMNS)
    (out_dir / "policy_vs_lqr.md").write_text(text)
    tables.write_csv(comparison, COLUMNS, out_dir / "policy_vs_lqr.csv")


__all__ = ["COLUMNS", "policy_vs_lqr", "verdict", "write"]
