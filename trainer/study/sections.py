"""The report's sections of a study with a ``[choice]``: **Choice** (the declared score, every
arm's per-seed validation scores and their means, the chosen arm, ``rl+llm − rl+placebo`` on
the validation episodes, then the validation episodes' full tables) and **Targets** (the chosen
arm on the test episodes against :data:`TARGETS`, as trained and with the shield)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from trainer.arms import REFERENCE
from trainer.study import composite
from trainer.study.choice import Choice, definition, means, per_seed_scores
from trainer.study.compare import compare
from trainer.study.errors import StudyError
from trainer.study.spec import Study
from trainer.study.stats import ArmStat, Interval, arm_stats, ratio_of_sums, to_float, training_seed
from trainer.study.tables import PAIRED, UNPAIRED, fmt, interval, table

Block = Callable[[Sequence[Mapping[str, Any]], str, str], list[str]]  # rows, heading, figure
# The chosen method's targets, declared with the teaching study (issue 26): (setting, metric,
# the bar, what it says). A bar of None is the teacher's own mean over the same episodes. The
# speed is issue 26's "mean per-seed speed (trainer.evaluate's, over decisions)": per run the
# ego's speed after each decision averaged over all the run's decisions (an episode weighs by
# its length), the bar the teacher's averaged over all its decisions (:func:`_over_decisions`).
TARGETS: tuple[tuple[str, str, float | None, str], ...] = (
    ("dilu", "success", 0.95, "success in DiLu's setting"),
    ("dilu", "mean_speed", None, "mean speed [m/s] in DiLu's setting, against the teacher's"),
    ("train", "success", 0.97, "success in the training setting"),
)
# The shaping against its placebo (issue 26: how much of the match term's gain is the teacher's
# information), on the validation episodes and, where [choice] also_test names both, on the
# test episodes of every setting, with and without the shield (:func:`placebo_lines`).
PLACEBO_PAIR = ("rl+llm", "rl+placebo")


def _scores_table(scores: Mapping[str, Mapping[int, float]], among: Sequence[str],
                  chosen: str | None, metric: str) -> list[str]:  # fmt: skip
    seeds = sorted({s for per_seed in scores.values() for s in per_seed})
    averages = means(scores)
    body = []
    for arm, per_seed in scores.items():
        name = f"**{arm}** (chosen)" if arm == chosen else arm
        cells = [name, "yes" if arm in among else "no"]
        cells += [fmt(per_seed[s], metric) if s in per_seed else "–" for s in seeds]
        body.append([*cells, fmt(averages[arm], metric)])
    return table(["arm", "candidate", *(f"seed {s}" for s in seeds), "mean over seeds"], body)


def choice_lines(
    study: Study, choice: Choice | None, episodes: Sequence[Mapping[str, Any]], block: Block
) -> list[str]:
    """The Choice section: ``episodes`` the study's (marked), ``block`` draws a setting's
    tables (:func:`trainer.study.report` passes its own)."""
    spec = study.choice
    if spec is None:
        return []
    rows = [r for r in episodes if r["env"] == spec.env and r["setting"] == spec.tag]
    last = spec.seed0 + spec.episodes - 1
    lines = [
        f"## Choice: the screening runs on validation episodes (`{spec.tag}`)",
        "",
        f"- declared in the study file before the runs: score `{spec.score}`, "
        f"{definition(spec.score)}; {spec.episodes} validation episodes per run in the "
        f"`{spec.setting}` setting, seeds {spec.seed0}..{last} (apart from every test "
        f"episode), unshielded; candidates {', '.join(spec.among)}; the chosen arm trained "
        f"again on seeds {', '.join(map(str, spec.confirm_seeds))} and tested with the "
        "references; "
        + (
            f"{', '.join(spec.also_test)} tested on the test episodes too (`also_test`, "
            "no part of the choice; the study file says when it was declared); "
            if spec.also_test
            else ""
        )
        + "the other arms are reported here on their validation figures only",
    ]
    if choice is None:
        lines += ["- **not made yet**: it waits for every candidate's validation episodes", ""]
        try:
            scores = per_seed_scores(rows, spec.score) if rows else {}
        except StudyError as exc:
            scores, lines = {}, [*lines, f"(validation scores so far: {exc})", ""]
        if scores:
            lines += ["Validation scores so far (per seed):", ""]
            lines += [*_scores_table(scores, spec.among, None, spec.score), ""]
    else:
        speed = (
            f"; the teacher's mean speed on them {choice.teacher_mean_speed:.2f} m/s (the bar: "
            f"{composite.SPEED_RATIO:g} x, {composite.SPEED_RATIO * choice.teacher_mean_speed:.2f}"
            " m/s)"
            if choice.teacher_mean_speed is not None
            else ""
        )
        mean = choice.means[choice.chosen]
        lines += [
            f"- chosen: **{choice.chosen}**, mean {spec.score} {fmt(mean, spec.score)} over its "
            f"seeds (the best mean of the candidates; a tie to the first in the study's arms), "
            f"written {choice.written} to `choice.json`{speed}",
            "",
            f"Per-seed {spec.score} (each run's mean over its validation episodes) and the mean "
            "over seeds:",
            "",
            *_scores_table(choice.scores, spec.among, choice.chosen, spec.score),
            "",
        ]
    lines += placebo_lines(rows, "on the validation episodes")
    heading = f"### {spec.env}, validation episodes in the `{spec.setting}` setting (`{spec.tag}`"
    heading += f", {spec.episodes} episodes per run)"
    return [*lines, *block(rows, heading, f"{spec.env}-{spec.tag}.png")]


def placebo_lines(rows: Sequence[Mapping[str, Any]], where: str) -> list[str]:
    """``rl+llm − rl+placebo`` of success (and success at speed where marked) on ``rows``, the
    episodes of one env, setting and shield (``where`` says which), paired by episode seed
    where both arms drove the same episodes; [] unless both arms are in them."""
    a, b = PLACEBO_PAIR
    arms = {r["arm"] for r in rows}
    if a not in arms or b not in arms:
        return []
    metrics = ["success"]
    if all(composite.SUCCESS_AT_SPEED in r for r in rows):
        metrics.append(composite.SUCCESS_AT_SPEED)
    parts = []
    for metric in metrics:
        found = compare(rows, a, b, metric)
        parts.append(
            f"{metric} {interval(found.difference, metric, True)} (P({a} better) "
            f"{interval(found.improvement, 'success')}; {PAIRED if found.paired else UNPAIRED})"
        )
    return [f"- {a} − {b} {where}: " + "; ".join(parts), ""]


OVER_DECISIONS = "mean_speed"  # the target metric averaged over decisions, not episodes


def _over_decisions(rows: Sequence[Mapping[str, Any]]) -> tuple[list[float], Interval]:
    """Per training seed (in order; the reference's alone) the mean speed over all its
    decisions, ``sum(mean_speed x decisions) / sum(decisions)`` of its episodes (as
    ``trainer.evaluate``'s summary), and the mean over seeds with its 95% interval."""
    by_seed: dict[int | None, tuple[list[float], list[float]]] = {}
    for row in rows:
        nums, dens = by_seed.setdefault(training_seed(row["seed"]), ([], []))
        decisions = to_float(row["decisions"])
        nums.append(to_float(row["mean_speed"]) * decisions)
        dens.append(decisions)
    order = sorted(by_seed, key=lambda s: -1 if s is None else s)
    return ratio_of_sums([by_seed[s][0] for s in order], [by_seed[s][1] for s in order])


def _chosen(
    rows: Sequence[Mapping[str, Any]], arm: str, metric: str
) -> tuple[list[float], Interval] | None:
    """The chosen arm's per-seed values of ``metric`` and their mean with its interval."""
    own = [r for r in rows if r["arm"] == arm]
    if not own:
        return None
    if metric == OVER_DECISIONS:
        return _over_decisions(own)
    stat: ArmStat = arm_stats(own, metric)[0]
    return list(stat.per_seed.values()), stat.interval


def _bar(rows: Sequence[Mapping[str, Any]], metric: str, bar: float | None) -> float | None:
    if bar is not None:
        return bar
    reference = [r for r in rows if r["arm"] == REFERENCE]
    if not reference:
        return None
    if metric == OVER_DECISIONS:
        return _over_decisions(reference)[0][0]
    return next(iter(composite.teacher_mean_speeds(reference).values()))


def target_lines(study: Study, episodes: Sequence[Mapping[str, Any]]) -> list[str]:
    """The Targets section: the chosen arm's per-seed values and mean with its 95% interval on
    the test episodes of each target's setting, as trained and (with ``[evaluation] shield``)
    with the shield, against the target's bar; a target whose setting was not tested is left
    out."""
    chosen, spec = study.chosen, study.choice
    if chosen is None or spec is None:
        return []
    settings = study.settings_of(spec.env)
    shields = (False, True) if study.shield else (False,)
    body = []
    for setting, metric, bar, what in TARGETS:
        if setting not in settings:
            continue
        cells = [what]
        for shield in shields:
            rows = [r for r in episodes if (r["env"], r["setting"], r["shield"]) ==
                    (spec.env, setting, shield)]  # fmt: skip
            found, level = _chosen(rows, chosen, metric), _bar(rows, metric, bar)
            if found is None or level is None:
                cells += ["–", "–", "–", "not evaluated yet"]
                continue
            values, mean = found
            per_seed = ", ".join(fmt(v, metric) for v in values)
            met = not math.isnan(mean.point) and mean.point >= level
            cells += [fmt(level, metric), per_seed, interval(mean, metric),
                      "**met**" if met else "not met"]  # fmt: skip
        body.append(cells)
    header = ["target"]
    for shield in shields:
        on = " (shield)" if shield else ""
        header += [f"bar{on}", f"per seed{on}", f"mean [95%]{on}", f"by the mean{on}"]
    return [
        f"## Targets: the chosen arm, {chosen}, on the test episodes",
        "",
        "Each target against the mean over the chosen arm's seeds of its per-seed values; the "
        "speed is trainer.evaluate's, over decisions (per run the ego's speed after each "
        "decision averaged over all its decisions, so that an episode weighs by its length), "
        "its bar the teacher's (the llm reference's) over all its decisions on the same "
        "episodes; the per-seed values first, then the mean with its 95% interval:",
        "",
        *table(header, body),
        "",
    ]
