"""A sweep's trials on Ray Tune: the Tuner (new, or restored from ``<out>/tune``), the Ray
cluster it runs on (started here and stopped at the end, or joined with ``--address``), the
sweep's oracle, and the summary of the trials (``<out>/results.csv``)."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import os
import socket
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trainer.launch import is_done, read_progress
from trainer.sweep.grid import Sweep, SweepError, Trial
from trainer.sweep.names import trial_name
from trainer.sweep.trial import Command, Setup, is_loopback, run_trial

log = logging.getLogger(__name__)

INSTALL = "pip install 'llm-reward-oracle[sweep]'"
PLAN = "sweep.json"  # the sweep's grid, checked when it is run again
TUNE_DIR = "tune"  # Tune's experiment (state, per-trial results) under <out>
SUMMARY = "results.csv"


@dataclass
class Options:
    """How to run a sweep (the command line's options beside the grid)."""

    out: Path
    oracle_url: str | None = None  # None: start one for the sweep if a trial is shaped
    oracle_chain: str = "cache,heuristic"
    cpus_per_trial: float = 1.0
    max_failures: int = 2
    address: str | None = None  # join this Ray cluster; None: start a local one
    num_cpus: int | None = None  # of the local cluster (default: this machine's)
    ray_temp_dir: Path | None = None  # of the local cluster (Ray's default: /tmp/ray)
    report_every: float = 1.0  # [s] between looks at a trial's progress.json

    def check(self) -> None:
        if not self.cpus_per_trial > 0:
            raise SweepError(f"--cpus-per-trial must be > 0, got {self.cpus_per_trial}")
        if self.max_failures < 0:
            raise SweepError(f"--max-failures must be >= 0, got {self.max_failures}")
        if self.num_cpus is not None and self.num_cpus < 1:
            raise SweepError(f"--num-cpus must be >= 1, got {self.num_cpus}")
        if self.address and (self.num_cpus is not None or self.ray_temp_dir is not None):
            raise SweepError("--num-cpus and --ray-temp-dir are for the local cluster; "
                             "a cluster joined with --address has its own")  # fmt: skip
        if self.address is None:
            cpus = self.num_cpus or os.cpu_count() or 1
            if self.cpus_per_trial > cpus:
                raise SweepError(f"--cpus-per-trial {self.cpus_per_trial} is more than the "
                                 f"local cluster's {cpus} CPUs (--num-cpus)")  # fmt: skip
        if not self.report_every > 0:
            raise SweepError(f"--report-every must be > 0 seconds, got {self.report_every}")


def import_tune() -> Any:
    """``ray.tune``, or a SweepError that says how to install it."""
    try:
        from ray import tune
    except ImportError as exc:
        raise SweepError(f"a sweep runs on Ray Tune, which is not installed ({exc}): "
                         f"{INSTALL}") from None  # fmt: skip
    return tune


def check_plan(out: Path, sweep: Sweep, trials: Sequence[Trial]) -> None:
    """Write ``<out>/sweep.json``, or check that a rerun asks for the same trials."""
    plan = {**sweep.to_dict(), "trials": [t.name for t in trials]}
    path = out / PLAN
    if path.is_file():
        try:
            before = json.loads(path.read_text(encoding="utf-8"))
        except ValueError as exc:
            raise SweepError(f"{path} is not valid JSON: {exc}") from exc
        if before != json.loads(json.dumps(plan)):
            differ = sorted(k for k in plan if before.get(k) != plan[k])
            raise SweepError(f"{out} holds a sweep with other {', '.join(differ)} (see {path}):"
                             " give another --out, or rerun it as it was")  # fmt: skip
        return
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(plan, indent=2))


@contextlib.contextmanager
def ray_cluster(options: Options) -> Iterator[None]:
    """Join ``options.address``, or start a local cluster (stopped at the end)."""
    import ray

    if options.address:
        ray.init(address=options.address)
    else:
        ray.init(
            num_cpus=options.num_cpus or os.cpu_count(),
            include_dashboard=False,
            _temp_dir=str(options.ray_temp_dir) if options.ray_temp_dir else None,
        )
    try:
        cpus = ray.cluster_resources().get("CPU", 0)
        if options.cpus_per_trial > cpus:
            raise SweepError(f"--cpus-per-trial {options.cpus_per_trial} is more than the "
                             f"cluster's {cpus:g} CPUs")  # fmt: skip
        yield
    finally:
        ray.shutdown()


def resources(cpus: float, here: bool) -> dict[str, float]:
    """A trial's Ray resources; ``here``: on this node only (its oracle is on the loopback),
    by a sliver of the node's own ``node:<ip>`` resource."""
    import ray

    found = {"cpu": cpus}
    if here:
        found[f"node:{ray.util.get_node_ip_address()}"] = 0.001
    return found


def _name(trial: Any) -> str:
    """Tune's trial name and directory: the sweep's own (``seed-0_shaping-oracle``)."""
    return trial_name(trial.config)


def _oracle(options: Options, shaped: bool, stack: contextlib.ExitStack) -> tuple[str, str | None]:
    """The oracle URL of the trials and the host it is reachable from (None: every host)."""
    if options.oracle_url is not None or not shaped:
        url = options.oracle_url or "http://127.0.0.1:8000"  # unused by unshaped trials
    else:
        from trainer.oracle_process import local_oracle

        url = stack.enter_context(local_oracle(options.out / "oracle", options.oracle_chain))
        print(f"the sweep's oracle ({options.oracle_chain}) at {url}; its cache and log in "
              f"{options.out / 'oracle'}", flush=True)  # fmt: skip
    host = socket.gethostname() if shaped and is_loopback(url) else None
    return url, host


def run(sweep: Sweep, trials: Sequence[Trial], shaped: bool, options: Options) -> int:
    """Run (or resume) the sweep; 0 when every trial finished, 1 when one failed, 130 when
    the sweep was interrupted (run it again to continue)."""
    tune = import_tune()
    out = options.out.resolve()
    options.out = out
    check_plan(out, sweep, trials)
    with contextlib.ExitStack() as stack:
        url, host = _oracle(options, shaped, stack)
        stack.enter_context(ray_cluster(options))
        commands = {t.name: Command.of(t, out / "runs" / t.name, url) for t in trials}
        setup = Setup(commands, host, options.report_every)
        trainable = tune.with_resources(
            tune.with_parameters(run_trial, setup=setup),
            resources(options.cpus_per_trial, here=host is not None),
        )
        path = out / TUNE_DIR
        if tune.Tuner.can_restore(path):
            print(f"resuming the sweep in {path} (finished trials are kept)", flush=True)
            tuner = tune.Tuner.restore(
                str(path), trainable, resume_unfinished=True, resume_errored=True
            )
        else:
            space = {"seed": tune.grid_search(sweep.seeds)}
            space.update({key: tune.grid_search(values) for key, values in sweep.grid.items()})
            tuner = tune.Tuner(
                trainable,
                param_space=space,
                tune_config=tune.TuneConfig(trial_name_creator=_name, trial_dirname_creator=_name),
                run_config=tune.RunConfig(
                    name=TUNE_DIR,
                    storage_path=str(out),
                    failure_config=tune.FailureConfig(max_failures=options.max_failures),
                    verbose=1,
                ),
            )
        grid = tuner.fit()
        errors = {_name_of(r): r.error for r in grid if r.error is not None}
    return summarize(out, trials, errors)


def _name_of(result: Any) -> str:
    return trial_name({k: v for k, v in result.config.items()})


def summarize(out: Path, trials: Sequence[Trial], errors: dict[str, Any]) -> int:
    """``<out>/results.csv`` (one row per trial, from its run directory), printed too."""
    rows = []
    for trial in trials:
        run_dir = out / "runs" / trial.name
        progress = read_progress(run_dir)
        state = "done" if is_done(run_dir) else "error" if trial.name in errors else "unfinished"
        rows.append({
            "trial": trial.name, **{k: v for k, v in trial.values.items()}, "state": state,
            "timesteps": progress.get("timesteps", 0), "total": progress.get("total", ""),
            "episodes": progress.get("episodes", ""),
            "recent_return": progress.get("recent_return", ""),
            "run_dir": str(run_dir),
        })  # fmt: skip
    with (out / SUMMARY).open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    for row in rows:
        ret = row["recent_return"]
        print(f"{row['trial']:<40} {row['state']:<10} {row['timesteps']}/{row['total']} steps"
              f"  return {ret if ret in ('', None) else f'{ret:.2f}'}")  # fmt: skip
    for name, error in errors.items():
        print(f"\n{name} failed: {error}")
    done = sum(row["state"] == "done" for row in rows)
    print(f"\n{done}/{len(rows)} trial(s) done; runs in {out / 'runs'}, Tune's results in "
          f"{out / TUNE_DIR}, summary {out / SUMMARY}")  # fmt: skip
    if done == len(rows):
        return 0
    if errors:
        return 1
    print("the sweep was interrupted: run the same command again to continue")
    return 130
