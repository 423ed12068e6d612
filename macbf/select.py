"""Choose a checkpoint on validation seeds: ``python -m macbf select [--option value ...]``.

The candidates are a training run's periodic checkpoints (``run_dir/checkpoints/step_*.pt``,
every ``step_every`` updates) and ``extra_checkpoints`` (by default the shipped 30-minute
``macbf/checkpoints/macbf_32.pt``, so that a longer checkpoint is chosen only if it is better).
Each is run on one random scenario per validation seed at ``agents`` agents, refined
(``macbf+refine``) and alone (``macbf``), and the rule of :func:`choose` picks one by the metric
:func:`metric_name` names: *refined safety at 1024 agents with goal reach >= 0.95*. When no
candidate qualifies, none is chosen, and the outputs say so.

The validation seeds must lie below ``test_seeds_from``, where the seeds of the report
(``python -m macbf.evaluate --seed``) begin. Writes, into ``out_dir``, ``selection.csv`` (every
candidate's validation figures, ``qualifies``, ``chosen``), ``selection.md`` and
``choice.json``. ``selection.csv`` is rewritten after each candidate, and a rerun keeps the rows
measured with the same settings on the same files (``--no-reuse`` measures all again), so the
command can be stopped, and rerun while the training goes on.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from common.cli import add_arguments, from_args
from macbf import evaluate, tables
from macbf.config import RolloutConfig, SelectConfig
from macbf.train import resolve_device

log = logging.getLogger(__name__)

COLUMNS = (
    "checkpoint",
    "step",
    "N",
    "seeds",
    "safety_refine",
    "goal_reach_refine",
    "safety_policy",
    "goal_reach_policy",
    "seconds",
    "qualifies",
    "chosen",
    "key",
)


@dataclass(frozen=True)
class Validation:
    """One candidate's figures on the validation seeds."""

    checkpoint: str  # path of the checkpoint file
    step: int  # its update count
    safety_refine: float  # pooled safety ratio of macbf+refine
    goal_reach_refine: float  # share of agents at their goal, macbf+refine
    safety_policy: float  # pooled safety ratio of the policy alone (macbf)
    goal_reach_policy: float  # share of agents at their goal, policy alone
    seconds: float = 0.0  # wall time of the two measurements
    key: str = ""  # the settings and file it was measured with (for reuse)


def metric_name(cfg: SelectConfig) -> str:
    """The selection metric in words."""
    return f"refined safety at {cfg.agents} agents with goal reach >= {cfg.min_goal_reach:g}"


def qualifies(v: Validation, min_goal_reach: float) -> bool:
    return v.goal_reach_refine >= min_goal_reach


def choose(rows: Sequence[Validation], min_goal_reach: float) -> Validation | None:
    """Among the rows whose refined goal reach is at least ``min_goal_reach``, the one with the
    highest refined safety; ties go to fewer updates (then to the earlier row). ``None`` when
    no row qualifies."""
    best: Validation | None = None
    for v in rows:
        if not qualifies(v, min_goal_reach):
            continue
        if best is None or (v.safety_refine, -v.step) > (best.safety_refine, -best.step):
            best = v
    return best


def candidates(cfg: SelectConfig) -> list[Path]:
    """The run's ``step_*.pt`` at multiples of ``step_every`` and the extra checkpoints."""
    paths = []
    for path in sorted((Path(cfg.run_dir) / "checkpoints").glob("step_*.pt")):
        step = int(path.stem.removeprefix("step_"))
        if step % cfg.step_every == 0:
            paths.append(path)
    for extra in cfg.extra_checkpoints:
        path = Path(extra)
        if not path.exists():
            raise FileNotFoundError(f"--extra-checkpoints: no such checkpoint {extra!r}")
        paths.append(path)
    unique = {p.resolve(): p for p in paths}
    if not unique:
        raise FileNotFoundError(f"no candidate: {cfg.run_dir}/checkpoints has no step_*.pt")
    return list(unique.values())


def settings_key(cfg: SelectConfig, path: Path) -> str:
    """A digest of what a row's figures depend on: episode settings, seeds, N and the file."""
    rollout = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(RolloutConfig)}
    for name in ("device", "num_threads", "progress"):
        rollout.pop(name)
    stat = path.stat()
    blob = [rollout, list(cfg.validation_seeds), cfg.agents, stat.st_size, stat.st_mtime_ns]
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]


def validate(path: Path, cfg: SelectConfig) -> Validation:
    """Measure one checkpoint: refined and policy alone, random scenarios, validation seeds."""
    device = resolve_device(cfg.device)
    step = int(torch.load(path, map_location="cpu", weights_only=False)["step"])
    cbf, policy = evaluate.load_networks(path, cfg, device)
    t0 = time.perf_counter()
    seeds, n = cfg.validation_seeds, cfg.agents
    refine = evaluate.measure("random", n, "macbf+refine", seeds, cfg, cbf, policy)
    alone = evaluate.measure("random", n, "macbf", seeds, cfg, cbf, policy)
    return Validation(
        checkpoint=str(path),
        step=step,
        safety_refine=refine["safety_ratio"],
        goal_reach_refine=refine["goal_reach"],
        safety_policy=alone["safety_ratio"],
        goal_reach_policy=alone["goal_reach"],
        seconds=time.perf_counter() - t0,
        key=settings_key(cfg, path),
    )


def read_rows(path: Path) -> list[Validation]:
    """The rows of an earlier ``selection.csv`` (none if there is no such file)."""
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return [
            Validation(
                checkpoint=r["checkpoint"],
                step=int(r["step"]),
                safety_refine=float(r["safety_refine"]),
                goal_reach_refine=float(r["goal_reach_refine"]),
                safety_policy=float(r["safety_policy"]),
                goal_reach_policy=float(r["goal_reach_policy"]),
                seconds=float(r["seconds"]),
                key=r["key"],
            )
            for r in csv.DictReader(fh)
        ]


def summary(chosen: Validation | None, cfg: SelectConfig) -> str:
    """The choice in one sentence."""
    if chosen is None:
        return (
            f"No candidate qualifies (refined goal reach >= {cfg.min_goal_reach:g} at "
            f"{cfg.agents} agents): none is chosen."
        )
    return (
        f"Chosen: {chosen.checkpoint} (update {chosen.step}): refined safety "
        f"{chosen.safety_refine:.4f}, goal reach {chosen.goal_reach_refine:.4f} at "
        f"{cfg.agents} agents."
    )


def write(
    rows: Sequence[Validation], lqr: dict[str, Any], cfg: SelectConfig, out_dir: Path
) -> Validation | None:
    """``selection.csv``, ``selection.md`` and ``choice.json`` of the rows so far; the choice."""
    chosen = choose(rows, cfg.min_goal_reach)
    listed = " ".join(str(s) for s in cfg.validation_seeds)
    table = [
        {**dataclasses.asdict(v), "N": cfg.agents, "seeds": listed,
         "qualifies": qualifies(v, cfg.min_goal_reach), "chosen": v is chosen}
        for v in rows
    ]  # fmt: skip
    tables.write_csv(table, COLUMNS, out_dir / "selection.csv")
    sentence = summary(chosen, cfg)
    seeds = ", ".join(str(s) for s in cfg.validation_seeds)
    head = (
        f"Metric: {metric_name(cfg)}; random scenarios, validation seeds {seeds}. "
        f"LQR on the same seeds: safety {lqr['safety_ratio']:.4f}, "
        f"goal reach {lqr['goal_reach']:.4f}.\n\n{sentence}\n\n"
    )
    (out_dir / "selection.md").write_text(head + tables.markdown(table, COLUMNS[:-1]))
    choice = {
        "metric": metric_name(cfg),
        "agents": cfg.agents,
        "min_goal_reach": cfg.min_goal_reach,
        "validation_seeds": list(cfg.validation_seeds),
        "candidates": len(rows),
        "qualifying": sum(qualifies(v, cfg.min_goal_reach) for v in rows),
        "chosen": None if chosen is None else dataclasses.asdict(chosen),
        "lqr": {k: lqr[k] for k in ("safety_ratio", "goal_reach")},
        "summary": sentence,
    }
    (out_dir / "choice.json").write_text(json.dumps(choice, indent=2) + "\n")
    return chosen


def select(cfg: SelectConfig) -> tuple[list[Validation], Validation | None]:
    """Validate every candidate (reusing matching rows) and choose; writes the outputs."""
    bad = [s for s in cfg.validation_seeds if s >= cfg.test_seeds_from]
    if bad:
        raise ValueError(
            f"validation seeds {bad} are test seeds (>= --test-seeds-from {cfg.test_seeds_from})"
        )
    if cfg.device == "cpu":
        torch.set_num_threads(cfg.num_threads)
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    earlier = read_rows(out_dir / "selection.csv") if cfg.reuse else []
    known = {(v.checkpoint, v.key): v for v in earlier}
    lqr = evaluate.measure("random", cfg.agents, "lqr", cfg.validation_seeds, cfg, None, None)
    paths = candidates(cfg)
    bar: Any = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(paths), desc="select", dynamic_ncols=True)
    rows: list[Validation] = []
    for path in paths:
        row = known.get((str(path), settings_key(cfg, path)))
        rows.append(row if row is not None else validate(path, cfg))
        rows.sort(key=lambda v: v.step)
        chosen = write(rows, lqr, cfg, out_dir)
        if bar is not None:
            bar.set_postfix(step=rows[-1].step, best=None if chosen is None else chosen.step)
            bar.update(1)
    if bar is not None:
        bar.close()
    return rows, choose(rows, cfg.min_goal_reach)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m macbf select", description=(__doc__ or "").split("\n")[0]
    )
    add_arguments(parser, SelectConfig)
    cfg = from_args(SelectConfig, parser.parse_args(argv))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    rows, chosen = select(cfg)
    log.info("%d candidates, metric: %s", len(rows), metric_name(cfg))
    log.info("%s (wrote %s)", summary(chosen, cfg), cfg.out_dir)


if __name__ == "__main__":
    main()
