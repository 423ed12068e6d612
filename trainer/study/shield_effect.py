"""What the shield changes: every arm of one setting of a study, without and with the shield at
test time, on the same episodes, and what the choice would have been with it.

A study evaluates with the shield where its file says so (``[evaluation] shield``: the test
episodes). An evaluation added later (issue 26: the teaching study's screening runs validated
with the shield, after its choice) is run with ``trainer.evaluate --shield`` on the same
episode seeds and tagged into the study's episode columns here, so that one table holds both.

* ``tag``: the episodes of ``trainer.evaluate`` output folders as rows of the study's
  ``episodes.csv`` (:data:`trainer.study.collect.EPISODE_COLUMNS`): ``arm`` is the policy,
  ``seed`` the training seed read from the run's name (``...-s<N>``; empty for the ``llm``
  reference), ``setting`` and ``shield`` as given. With ``--with``, the rows of a study's own
  ``episodes.csv`` of that setting come first.
* ``table``: per arm, success at speed (:mod:`trainer.study.composite`, against the teacher's
  mean speed *with the same shield state* over the same episodes) per training seed and as the
  mean with its two-level bootstrap interval, success, mean speed and the shield's
  replacements per decision, each without and with the shield; the paired difference
  shielded − unshielded of success (:func:`trainer.study.paired.paired_difference`, by episode
  seed); and the ranking by mean success at speed in each shield state.

::

    python -m trainer.study.shield_effect tag runs/val-dilu-shield/*/ --setting val-dilu \\
        --shield --with runs/studies/teaching/episodes.csv --out val-episodes.csv
    python -m trainer.study.shield_effect table val-episodes.csv --setting val-dilu \\
        --out results/teaching-validation-shield
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from trainer.study import stats
from trainer.study.collect import EPISODE_COLUMNS, write_csv
from trainer.study.composite import (
    REFERENCE_ARM,
    SPEED_RATIO,
    SUCCESS_AT_SPEED,
    mark_success_at_speed,
    teacher_mean_speeds,
)
from trainer.study.paired import episode_values, paired_difference
from trainer.study.tables import fmt, interval, table

_RUN_SEED = re.compile(r"-s(\d+)$")
_TRUE = {"true", "1", "yes"}


def _flag(value: Any) -> bool:
    return str(value).strip().lower() in _TRUE


def tag(folders: Sequence[Path], *, env: str, setting: str, shield: bool) -> list[dict[str, Any]]:
    """The episodes of ``trainer.evaluate`` output folders (each with its ``episodes.csv``) as
    study episode rows. A ValueError naming the folder when it has no ``episodes.csv`` or a run
    whose name has no ``-s<N>`` seed; the reference's member is ``oracle``."""
    rows: list[dict[str, Any]] = []
    for folder in folders:
        path = Path(folder) / "episodes.csv"
        if not path.is_file():
            raise ValueError(
                f"{folder}: no episodes.csv (is it a finished trainer.evaluate --out?)"
            )
        with path.open(newline="", encoding="utf-8") as f:
            for i, row in enumerate(csv.DictReader(f)):
                member, policy = row["member"], row["policy"]
                if policy == REFERENCE_ARM:
                    seed: int | str = ""
                else:
                    found = _RUN_SEED.search(member)
                    if found is None:
                        raise ValueError(
                            f"{path} row {i}: run {member!r} has no training seed in its name "
                            "(…-s<N>)"
                        )
                    seed = int(found.group(1))
                tagged: dict[str, Any] = {
                    "env": env, "setting": setting, "shield": shield, "arm": policy,
                    "seed": seed, "run": member, "episode_seed": row["seed"],
                }  # fmt: skip
                tagged.update({k: row[k] for k in EPISODE_COLUMNS if k in row and k not in tagged})
                rows.append(tagged)
    return rows


def read_rows(path: Path, setting: str | None = None) -> list[dict[str, Any]]:
    """A study ``episodes.csv``'s rows, those of ``setting`` only when it is given."""
    with Path(path).open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    if rows and "shield" not in rows[0]:
        raise ValueError(f"{path}: no 'shield' column; is it a study's episodes.csv?")
    return [r for r in rows if setting is None or r["setting"] == setting]


def _side(rows: Sequence[Mapping[str, Any]]) -> tuple[list[dict[str, Any]], float]:
    """The rows of one shield state with success at speed marked, and the teacher's mean speed."""
    (speed,) = teacher_mean_speeds([r for r in rows if r["arm"] == REFERENCE_ARM]).values()
    return mark_success_at_speed(rows), speed


def _stat(rows: Sequence[Mapping[str, Any]], arm: str, metric: str) -> stats.ArmStat | None:
    mine = [r for r in rows if r["arm"] == arm]
    return stats.arm_stats(mine, metric)[0] if mine else None


def _per_decision(rows: Sequence[Mapping[str, Any]], arm: str) -> float:
    mine = [r for r in rows if r["arm"] == arm]
    decisions = sum(int(r["decisions"]) for r in mine)
    return sum(int(r["shield_interventions"]) for r in mine) / decisions if decisions else math.nan


def effect(rows: Sequence[Mapping[str, Any]], setting: str) -> dict[str, Any]:
    """The figures of :func:`table_lines` from the study episode rows of ``setting``, both shield
    states, each with its ``llm`` reference on the same episode seeds."""
    rows = [r for r in rows if r["setting"] == setting]
    sides = {s: [r for r in rows if _flag(r["shield"]) == s] for s in (False, True)}
    for state, side in sides.items():
        if not any(r["arm"] == REFERENCE_ARM for r in side):
            raise ValueError(
                f"setting {setting!r}, shield {'on' if state else 'off'}: no rows of the teacher "
                f"({REFERENCE_ARM!r}), which success at speed needs"
            )
    marked: dict[bool, list[dict[str, Any]]] = {}
    speeds: dict[bool, float] = {}
    for state, side in sides.items():
        marked[state], speeds[state] = _side(side)
    arms = list(dict.fromkeys(r["arm"] for r in rows))
    out: dict[str, Any] = {"setting": setting, "teacher_speed": speeds, "arms": {}}
    for arm in arms:
        figures: dict[bool | str, Any] = {}
        for state in (False, True):
            marked_side = marked[state]
            figures[state] = {
                m: _stat(marked_side, arm, m) for m in (SUCCESS_AT_SPEED, "success", "mean_speed")
            }
            figures[state]["per_decision"] = _per_decision(marked_side, arm)
        both = all(figures[s]["success"] is not None for s in (False, True))
        figures["difference"] = (
            paired_difference(
                episode_values(marked[True], arm, "success"),
                episode_values(marked[False], arm, "success"),
                arms=(f"{arm} shielded", f"{arm} unshielded"),
            )
            if both
            else None
        )
        out["arms"][arm] = figures
    return out


def _mean(stat: stats.ArmStat | None) -> float:
    return math.nan if stat is None else stat.interval.point


def ranking(figures: Mapping[str, Any], shield: bool) -> list[str]:
    """The trained arms by mean success at speed in one shield state, best first."""
    arms = [
        a for a, f in figures["arms"].items()
        if a != REFERENCE_ARM and f[shield][SUCCESS_AT_SPEED] is not None
    ]  # fmt: skip
    return sorted(arms, key=lambda a: -_mean(figures["arms"][a][shield][SUCCESS_AT_SPEED]))


def table_lines(figures: Mapping[str, Any]) -> list[str]:
    """The markdown: one table of both shield states, then the ranking in each."""
    speeds = figures["teacher_speed"]
    header = [
        "arm", "success at speed per seed, shield off", "shield on",
        "mean success at speed, off", "on", "success, off", "on", "on − off (paired)",
        "mean speed [m/s], off", "on", "shield replacements per decision",
    ]  # fmt: skip
    body = []
    order = [REFERENCE_ARM, *ranking(figures, False)]
    order += [a for a in figures["arms"] if a not in order]
    for arm in order:
        f = figures["arms"][arm]
        cells = [arm if arm != REFERENCE_ARM else "llm (the teacher driving)"]
        for state in (False, True):
            s = f[state][SUCCESS_AT_SPEED]
            cells.append(
                "–" if s is None or not s.per_seed
                else " / ".join(fmt(v, SUCCESS_AT_SPEED) for v in s.per_seed.values())
            )  # fmt: skip
        for metric in (SUCCESS_AT_SPEED, "success"):
            for state in (False, True):
                s = f[state][metric]
                cells.append("–" if s is None else interval(s.interval, metric))
        diff = f["difference"]
        cells.append("–" if diff is None else interval(diff, "success", signed=True))
        for state in (False, True):
            s = f[state]["mean_speed"]
            cells.append("–" if s is None else f"{s.interval.point:.2f}")
        replaced = f[True]["per_decision"]
        cells.append("–" if math.isnan(replaced) else f"{replaced:.3f}")
        body.append(cells)
    lines = [
        f"# The shield's effect on setting `{figures['setting']}`",
        "",
        f"Success at speed: no collision and a mean speed of at least {SPEED_RATIO:g}× the "
        f"teacher's over the same episodes, with the same shield state (teacher: "
        f"{speeds[False]:.2f} m/s off, {speeds[True]:.2f} m/s on). Intervals: 95%, two-level "
        "bootstrap over training seeds and episodes; on − off paired by episode seed.",
        "",
        *table(header, body),
        "",
    ]
    for state in (False, True):
        ranked = ranking(figures, state)
        text = ", ".join(
            f"{a} {fmt(_mean(figures['arms'][a][state][SUCCESS_AT_SPEED]), SUCCESS_AT_SPEED)}"
            for a in ranked
        )
        lines.append(f"- By mean success at speed, shield {'on' if state else 'off'}: {text}.")
    return lines


def csv_rows(figures: Mapping[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for arm, f in figures["arms"].items():
        for state in (False, True):
            row: dict[str, Any] = {"setting": figures["setting"], "arm": arm, "shield": state}
            for metric in (SUCCESS_AT_SPEED, "success", "mean_speed"):
                s = f[state][metric]
                iv = s.interval if s is not None else stats.NAN_INTERVAL
                row.update({metric: iv.point, f"{metric}_low": iv.low, f"{metric}_high": iv.high})
            row["replacements_per_decision"] = f[state]["per_decision"]
            rows.append(row)
    return rows


CSV_COLUMNS = (
    "setting", "arm", "shield", SUCCESS_AT_SPEED, f"{SUCCESS_AT_SPEED}_low",
    f"{SUCCESS_AT_SPEED}_high", "success", "success_low", "success_high", "mean_speed",
    "mean_speed_low", "mean_speed_high", "replacements_per_decision",
)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m trainer.study.shield_effect",
        description="Every arm of one study setting without and with the shield, side by side.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("tag", help="trainer.evaluate outputs as a study's episode rows")
    t.add_argument("folders", nargs="+", type=Path, help="trainer.evaluate --out folders")
    t.add_argument("--env", default="highway", help="their env")
    t.add_argument("--setting", required=True, help="their setting's tag, e.g. val-dilu")
    t.add_argument("--shield", action=argparse.BooleanOptionalAction, required=True,
                   help="whether they were evaluated with --shield")  # fmt: skip
    t.add_argument("--with", dest="study", type=Path, default=None,
                   help="a study's episodes.csv whose rows of --setting come first")  # fmt: skip
    t.add_argument("--out", type=Path, required=True, help="the episode CSV to write")
    s = sub.add_parser("table", help="the table of one setting, both shield states")
    s.add_argument("episodes", type=Path, help="a study-format episodes.csv")
    s.add_argument("--setting", required=True, help="the setting's tag, e.g. val-dilu")
    s.add_argument("--out", type=Path, default=None,
                   help="write OUT.md and OUT.csv beside printing the table")  # fmt: skip
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "tag":
            rows = read_rows(args.study, args.setting) if args.study else []
            rows += tag(args.folders, env=args.env, setting=args.setting, shield=args.shield)
            write_csv(rows, args.out, EPISODE_COLUMNS)
            print(f"{len(rows)} episode rows -> {args.out}")
            return 0
        figures = effect(read_rows(args.episodes), args.setting)
    except (OSError, ValueError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    lines = table_lines(figures)
    print("\n".join(lines))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.with_suffix(".md").write_text("\n".join(lines) + "\n", encoding="utf-8")
        write_csv(csv_rows(figures), args.out.with_suffix(".csv"), CSV_COLUMNS)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
