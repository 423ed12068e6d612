"""The report's tables of one env and setting: the per-seed values first, then the means with
their 95% intervals, then the differences between arms with the probability of improvement
(paired by episode seed where both arms were evaluated on the same episodes,
:mod:`trainer.study.compare`), and the non-inferiority lines; and the cells they are made of."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from trainer.arms import ARMS, REFERENCE, Arm, base_name
from trainer.study.compare import by_seed, compare, is_paired
from trainer.study.composite import SUCCESS_AT_SPEED, metric_info
from trainer.study.references import Reference
from trainer.study.stats import ArmStat, Interval

SHARES = {"success", "crashed", "agreement", SUCCESS_AT_SPEED}  # shown as percentages
PAIRED, UNPAIRED = "paired", "unpaired (not the same episodes)"

__all__ = ["by_seed", "comparisons", "noninferiority_lines", "setting_section"]


def comparisons(
    arms: Sequence[str],
    catalog: Mapping[str, Arm] = ARMS,
    references: Sequence[Reference] = (),
) -> list[tuple[str, str]]:
    """The differences a report shows, ``arm − other`` for each ``other`` of the arm's
    ``compare`` (:class:`trainer.arms.Arm`: ``rl+llm − rl``, ``rl+surrogate − rl+llm``,
    ``rl+surrogate − rl``, ``rl+async − rl+llm``, ...; per prompt variant ``rl+llm/minimal −
    rl``, the other arm's same variant where it has variants), then every trained arm minus
    each of ``references`` (committed runs), then each reference minus the labels of its own
    ``compare``, where both are there."""
    pairs = []
    labels = {r.label for r in references}
    for label in arms:
        base, _, variant = label.partition("/")
        if base not in catalog:
            continue  # the llm reference, or a reference of committed runs
        for other in catalog[base].compare:
            if variant and other in catalog and catalog[other].asks_oracle:
                other = f"{other}/{variant}"
            pairs.append((label, other))
    trained = [a for a in arms if base_name(a) in catalog]
    pairs += [(a, r) for a in trained for r in arms if r in labels]
    pairs += [(r.label, other) for r in references if r.label in arms for other in r.compare]
    return [(a, b) for a, b in dict.fromkeys(pairs) if a in arms and b in arms]


def fmt(value: float, metric: str) -> str:
    if math.isnan(value):
        return "–"
    return f"{value:.0%}" if metric in SHARES else f"{value:.2f}"


def interval(iv: Interval, metric: str, signed: bool = False) -> str:
    if math.isnan(iv.point):
        return "–"
    spec = ".0%" if metric in SHARES else ".2f"
    spec = ("+" if signed else "") + spec
    if math.isnan(iv.low):
        return f"{iv.point:{spec}}"
    return f"{iv.point:{spec}} [{iv.low:{spec}}, {iv.high:{spec}}]"


def table(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
        *("| " + " | ".join(row) + " |" for row in body),
    ]


def label(arm: str) -> str:
    if base_name(arm) == REFERENCE:
        return arm.replace(REFERENCE, f"{REFERENCE} (the teacher driving)", 1)
    return arm


def noninferiority_lines(
    rows: Sequence[Mapping[str, Any]],
    arms: Sequence[str],
    margins: Mapping[str, tuple[str, float]],
    metric: str = "success",
) -> list[str]:
    """One line per ``arm: (reference, margin)`` of ``margins`` whose arms both have episodes:
    the difference ``arm − reference`` of ``metric`` with its 95% interval (paired where both
    share their episode seeds), and whether its lower end is above ``−margin``
    (non-inferiority shown) or not."""
    lines = []
    for name in arms:
        base, _, variant = name.partition("/")
        if base not in margins:
            continue
        reference, margin = margins[base]
        reference += f"/{variant}" if variant else ""
        if reference not in arms:
            continue
        found = compare(rows, name, reference, metric)
        diff = found.difference
        if math.isnan(diff.low):
            continue
        shown = diff.low > -margin
        verdict = (
            "**non-inferior** at this margin" if shown else "non-inferiority **not shown**"
        )  # fmt: skip
        how = " (paired by episode seed)" if found.paired else ""
        lines.append(
            f"- Non-inferiority of {metric_info(metric)[0]}, margin {margin * 100:g} points: "
            f"{name} − {reference} = {interval(diff, metric, True)}{how}; the lower end of the "
            f"95% interval, {diff.low:+.1%}, is {'above' if shown else 'not above'} "
            f"{-margin:+.0%}: {verdict}."
        )
    return lines


def setting_section(
    rows: Sequence[Mapping[str, Any]],
    stats: Mapping[str, list[ArmStat]],
    heading: str,
    noninferiority: Mapping[str, tuple[str, float]] | None = None,
    catalog: Mapping[str, Arm] = ARMS,
    references: Sequence[Reference] = (),
) -> list[str]:
    """The tables of one env and setting: per-seed values, means, differences (between the
    arms ``catalog`` says each is compared with, and with the ``references``), and the
    non-inferiority lines of ``noninferiority`` (arm -> (reference, margin))."""
    metrics = list(stats)
    labels = [metric_info(m)[0] for m in metrics]
    arms = [s.arm for s in stats[metrics[0]]]
    lines = [heading, "", "Per training seed (the mean over that run's episodes):", ""]
    body = []
    for arm in arms:
        first = next(s for s in stats[metrics[0]] if s.arm == arm)
        seeds: list[int | None] = [*sorted(first.per_seed)] or [None]
        for seed in seeds:
            cells = [label(arm), "–" if seed is None else str(seed)]
            for m in metrics:
                s = next(x for x in stats[m] if x.arm == arm)
                cells.append(fmt(s.interval.point if seed is None else s.per_seed[seed], m))
            body.append(cells)
    lines += table(["arm", "seed", *labels], body)
    lines += ["", "Mean over seeds with its 95% bootstrap interval (reference: over episodes):"]
    lines += [""]
    body = []
    for arm in arms:
        first = next(s for s in stats[metrics[0]] if s.arm == arm)
        cells = [label(arm), str(len(first.per_seed) or "–"), str(first.episodes)]
        cells += [interval(next(x for x in stats[m] if x.arm == arm).interval, m) for m in metrics]
        body.append(cells)
    lines += table(["arm", "seeds", "episodes", *labels], body)
    pairs = comparisons(arms, catalog, references)
    if pairs:
        lines += [
            "",
            "Differences (first arm minus second, 95% interval) and the probability that a "
            "seed of the first arm does better than one of the second (P(improvement), by "
            "each metric's better direction); paired by episode seed where both arms were "
            "evaluated on the same episodes (Method), else unpaired:",
            "",
        ]
        body = []
        for a, b in pairs:
            paired = is_paired(rows, a, b)
            found = {m: compare(rows, a, b, m, higher_is_better=metric_info(m)[1], paired=paired)
                     for m in metrics}  # fmt: skip
            how = PAIRED if paired else UNPAIRED
            diffs = [interval(found[m].difference, m, True) for m in metrics]
            probs = [interval(found[m].improvement, "success") for m in metrics]
            body += [[f"{a} − {b}", *diffs, how], [f"P({a} better than {b})", *probs, how]]
        lines += table(["comparison", *labels, "episodes"], body)
    checks = noninferiority_lines(rows, arms, noninferiority or {})
    if checks:
        lines += ["", *checks]
    return lines
