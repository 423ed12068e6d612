"""Evaluate driving policies on the same seeded episodes: DQNs of any arm, and the teacher.

* ``rl`` (``--rl``): a DQN trained on the env reward (``RUN/config.json`` ``"shaping": "none"``);
* ``llm``: the oracle itself: at every decision it is asked with the wire contract's
  observation (:class:`trainer.observation.OracleObserver`) and its action is taken;
* ``rl+llm`` (``--rl-llm``): a DQN trained with the oracle-shaped reward (``"shaping": "oracle"``);
* ``--runs``: runs of any arm (:mod:`trainer.arms`), each grouped into a policy by its
  ``config.json``: its ``arm`` (a study's label), else its ``method`` (``rl+dqfd+shield``, ...),
  else, for a run written before either, ``rl`` for shaping ``none`` and ``rl+llm`` for
  ``oracle``.

``--shield`` evaluates every policy with the safety shield on: each action is passed through
:func:`trainer.teaching.shield.shielded` with the oracle's answer for that state (an action the
answer marks ``unsafe`` is replaced by its recommendation, or the safest unmarked action)
before it is executed; the replacements are counted per episode (``shield_interventions``).

Episode ``k`` is ``env.reset(seed=seed0 + k)`` for every policy and every run. The oracle is
asked for every state any policy visits (``/recommend/batch``, one call per decision of up to
``batch`` episodes driven side by side); its answer is the ``llm`` policy's action and the
reference of the agreement of the others. Metrics per policy (over all its runs and episodes):

* mean env return: highway-env's own reward summed over the episode (never the shaped one);
* success rate: share of episodes without a collision of the ego at any step (other vehicles
  running into it included); collision rate = 1 - success rate;
* mean speed [m/s]: the ego's speed after every decision, averaged over all decisions;
* lane changes per minute: the ego's lane index changing between two consecutive decisions
  while it stays on the same road segment, per minute of simulated driving
  (``benchmarks/heuristic_driver.py`` drives its episodes through this evaluation, with these
  definitions);
* agreement: share of decisions whose action equals the oracle's recommendation for that state
  (asked with the policy's own previous action as ``last_action``; 1.0 for ``llm`` by design);
* FASTER<->SLOWER flips per minute: two consecutive decisions that are FASTER then SLOWER or
  SLOWER then FASTER (a smoothness figure; lower is smoother).

The environment is the ``EnvConfig`` the runs were trained with (``RUN/config.json`` ``"env"``),
or with ``--preset NAME`` a named setting of :data:`trainer.envs.PRESETS` (``dilu``: the setting
of the published LLM drivers, DiLu, Wen et al., ICLR 2024: ``highway-v0``, 4 lanes, density 2,
30 s), with ``--env-config`` overrides on top; ``--slow`` switches the highway to ``highway-v0``
(15 Hz simulation) instead of ``highway-fast-v0``. Outputs in ``--out``: ``results.csv`` (one
row per policy), ``episodes.csv`` (one row per episode and run), ``results.md``, PNG learning
curves and metric bars (:mod:`trainer.plots`) and MP4 videos of the first ``--videos`` episodes
of every policy (its first run; :mod:`trainer.video`). The CSVs are written first; a run
without Monitor logs (a committed model directory: ``model.zip`` and ``config.json``) has no
learning curve, which ``results.md`` says.

    python -m trainer.evaluate --env highway --rl runs/rl-s0 runs/rl-s1 \\
        --rl-llm runs/shaped-s0 runs/shaped-s1 --oracle-url http://127.0.0.1:8000 \\
        --episodes 20 --seed0 1000 --videos 1 --out runs/eval-highway
    python -m trainer.evaluate --runs runs/studies/teaching/runs/highway-rl-*-s0 --shield
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.cli import add_arguments, from_args, option
from oracle_service.contract.schemas import EnvName, PromptVariant
from trainer.arms import REFERENCE
from trainer.client import OracleClient, url_list
from trainer.envs import PRESETS, EnvConfig, preset
from trainer.errors import OracleRequestFailed, OracleUnavailable, RunError
from trainer.evaluation.driving import connect, evaluate
from trainer.evaluation.report import (
    format_table,
    write_csv,
    write_episodes_csv,
    write_figures,
    write_markdown,
)
from trainer.evaluation.results import EpisodeResult, summarize
from trainer.evaluation.runs import (
    POLICY_NAMES,
    DQNPolicy,
    OraclePolicy,
    Policy,
    Run,
    group_runs,
    load_run,
    training_prompt,
)
from trainer.evaluation.setting import resolve_env_config
from trainer.video import VideoConfig

log = logging.getLogger(__name__)


@dataclass
class EvalOptions:
    """The options of ``python -m trainer.evaluate`` (``--help`` shows each field's doc)."""

    env: EnvName | None = field(
        default=None,
        metadata=option(
            "the env to evaluate on; runs trained on another env are an error",
            show=lambda _: "the runs' env, else highway",
        ),
    )
    rl: tuple[Path, ...] = field(default=(), metadata=option("runs of policy rl", metavar="RUN"))
    rl_llm: tuple[Path, ...] = field(
        default=(), metadata=option("runs of policy rl+llm", metavar="RUN")
    )
    runs: tuple[Path, ...] = field(
        default=(),
        metadata=option(
            "runs of any arm, each grouped into a policy by its config.json's arm, else its "
            "method, else (an older run) rl for shaping none and rl+llm for oracle",
            metavar="RUN",
        ),
    )
    policies: str | None = field(
        default=None,
        metadata=option(
            "comma-separated subset of rl,llm,rl+llm and the policies of --runs",
            show=lambda _: "llm plus those given runs",
        ),
    )
    shield: bool = field(
        default=False,
        metadata=option(
            "every policy with the safety shield on: an action the oracle's answer marks unsafe "
            "is replaced before it is executed (trainer.teaching.shield), the replacements "
            "counted per episode"
        ),
    )
    oracle_url: str = field(
        default="http://127.0.0.1:8000",
        metadata=option("the oracle's URL, or several: a,b,c", env="ORACLE_URL", parse=url_list),
    )
    api_key: str | None = field(
        default=None, metadata=option("X-API-Key of the oracle", env="ORACLE_API_KEY")
    )
    oracle_timeout: float = 30.0  # [s] per oracle request
    oracle_wait: float = 5.0  # [s] to wait for the oracle's /ready
    prompt: PromptVariant | None = field(
        default=None,
        metadata=option(
            "prompt variant asked of the oracle",
            show=lambda _: "the rl+llm runs' config.json 'prompt', else full",
        ),
    )
    episodes: int = 20  # episodes per run
    seed0: int = 1000  # episode k uses seed seed0 + k
    videos: int = 1  # film the first N episodes of every policy
    fps: int = 15  # [frames/s] of the videos
    slow: bool = False  # evaluate on highway-v0 (15 Hz simulation), not the runs' fast setting
    preset: str | None = field(
        default=None,
        metadata=option(
            f"a named env setting ({', '.join(PRESETS)}) instead of the runs' training one; "
            "dilu: DiLu's highway-v0, 4 lanes, density 2, 30 s",
            metavar="NAME",
            show=lambda _: "the runs' training EnvConfig",
        ),
    )
    env_config: dict[str, Any] | None = field(
        default=None,
        metadata=option(
            'EnvConfig overrides, e.g. \'{"vehicles_density": 1.5, "duration": 40}\'',
            parse=json.loads,
            metavar="JSON",
        ),
    )
    batch: int = 16  # episodes driven side by side (one oracle batch)
    smooth: int = 20  # [episodes] rolling mean of the learning curves
    out: Path | None = field(
        default=None,
        metadata=option("output directory", show=lambda _: "runs/eval-ENV, or runs/eval-PRESET"),
    )

    def __post_init__(self) -> None:
        for name in ("episodes", "batch", "fps", "smooth"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")
        if self.videos < 0:
            raise ValueError(f"--videos must be >= 0, got {self.videos}")
        if self.env_config is not None and not isinstance(self.env_config, dict):
            raise ValueError(f"--env-config must be a JSON object, got {self.env_config!r}")
        if self.preset is not None:
            preset(self.preset)  # raises for an unknown preset, naming the known ones
        self.chosen()  # raises for a bad --policies

    def chosen(self) -> list[str] | None:
        """The names of ``--policies`` (None: all), checked as far as the command line tells:
        a name but those of the flags needs ``--runs`` (its runs' policies are read later)."""
        if self.policies is None:
            return None
        chosen = [p.strip() for p in self.policies.split(",") if p.strip()]
        unknown = [p for p in chosen if p not in POLICY_NAMES]
        if not chosen or (unknown and not self.runs):
            raise ValueError(
                f"--policies {self.policies!r}: choose from {','.join(POLICY_NAMES)} (or the "
                "policies of --runs)"
            )
        for policy, flag, given in (("rl", "--rl", self.rl), ("rl+llm", "--rl-llm", self.rl_llm)):
            if policy in chosen and not given and not self.runs:
                raise ValueError(f"policy {policy} needs {flag} RUN [RUN ...] (or --runs)")
        return chosen

    def policy_list(self, groups: Mapping[str, Sequence[Run]]) -> list[str]:
        """The policies to evaluate: ``rl``, ``llm``, ``rl+llm``, then the other policies of
        ``groups`` (policy -> runs) in the order given; of those, ``--policies`` only."""
        names = [p for p in POLICY_NAMES if p == REFERENCE or groups.get(p)]
        names += [p for p in groups if p not in POLICY_NAMES]
        chosen = self.chosen()
        if chosen is None:
            return names
        unknown = [p for p in chosen if p not in names]
        if unknown:
            raise ValueError(
                f"--policies {self.policies!r}: {unknown} are not policies of the runs given; "
                f"they are {','.join(names)}"
            )
        return [p for p in names if p in chosen]


def parse_args(argv: list[str] | None = None) -> EvalOptions:
    """The options of a ``python -m trainer.evaluate`` command line (exit 2 when invalid)."""
    parser = argparse.ArgumentParser(
        prog="python -m trainer.evaluate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(parser, EvalOptions)
    namespace = parser.parse_args(argv)
    try:
        return from_args(EvalOptions, namespace)
    except ValueError as exc:
        parser.error(str(exc))


@dataclass
class _Setup:
    """What an evaluation needs before it drives: runs, env, prompt, output folder, members."""

    policies: list[str]
    runs: dict[str, list[Run]]  # policy -> its runs (only the policies evaluated)
    env_config: EnvConfig
    origin: str  # where env_config comes from, in words
    prompt: str
    out: Path
    members: dict[str, list[Policy]]


def _setup(args: EvalOptions) -> _Setup:
    """Load and check the runs and their models; raises RunError or ValueError."""
    groups = group_runs(args.rl, args.rl_llm, args.runs)
    policies = args.policy_list(groups)
    runs = {p: groups[p] for p in policies if p in groups}
    trained = [run for policy_runs in runs.values() for run in policy_runs]
    env_config, origin = resolve_env_config(
        trained, args.env, args.slow, args.env_config, preset=args.preset
    )
    members: dict[str, list[Policy]] = {
        p: [OraclePolicy()] if p == REFERENCE else [DQNPolicy.load(run) for run in runs[p]]
        for p in policies
    }
    return _Setup(
        policies=policies,
        runs=runs,
        env_config=env_config,
        origin=origin,
        prompt=args.prompt or training_prompt(trained),
        out=args.out or Path("runs") / f"eval-{args.preset or env_config.env}",
        members=members,
    )


def _oracle_chain(client: OracleClient) -> list[str] | None:
    try:
        return list(client.backend().get("chain", []))
    except OracleRequestFailed as exc:
        log.warning("could not ask the oracle for its chain: %s", exc)
        return None


def _write_outputs(
    args: EvalOptions, setup: _Setup, results: list[EpisodeResult], chain: list[str] | None
) -> list[Path]:
    """The CSVs (first: a figure that fails leaves the numbers written), the figures (learning
    curves of the runs with Monitor logs) and ``results.md``; the paths written (videos
    included)."""
    out, title = setup.out, setup.env_config.env_id
    summaries = summarize(results)
    tables = [
        write_csv(summaries, out / "results.csv"),
        write_episodes_csv(results, out / "episodes.csv"),
    ]
    figures = write_figures(results, summaries, setup.runs, out, window=args.smooth, title=title)
    videos = [r.video for r in results if r.video]
    markdown = write_markdown(
        summaries,
        out / "results.md",
        env_config=setup.env_config,
        env_origin=setup.origin,
        episodes=args.episodes,
        seed0=args.seed0,
        oracle_url=args.oracle_url,
        runs=setup.runs,
        prompt=setup.prompt,
        oracle_chain=chain,
        figures=figures,
        videos=videos,
        shield=args.shield,
    )
    return [*tables, markdown, *figures, *(Path(v) for v in videos)]


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    logging.getLogger("httpx").setLevel(logging.WARNING)  # not a line per oracle request
    try:
        setup = _setup(args)
        setup.out.mkdir(parents=True, exist_ok=True)
        client = connect(
            args.oracle_url,
            args.api_key,
            timeout=args.oracle_timeout,
            ready_timeout=args.oracle_wait,
        )
    except (RunError, ValueError, OracleUnavailable) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    env_id, prompt = setup.env_config.env_id, setup.prompt
    policies = ", ".join(setup.policies)
    shield = ", with the shield" if args.shield else ""
    log.info("evaluating %s on %s (%s), prompt %r%s", policies, env_id, setup.origin, prompt,
             shield)  # fmt: skip
    with client:
        chain = _oracle_chain(client)
        results = evaluate(
            setup.members,
            setup.env_config,
            args.episodes,
            args.seed0,
            client,
            prompt=prompt,
            videos=args.videos,
            video_dir=setup.out / "videos",
            video=VideoConfig(fps=args.fps),
            batch=args.batch,
            shield=args.shield,
        )
    written = _write_outputs(args, setup, results, chain)
    print(format_table(summarize(results), args.shield))
    print("\nwrote:")
    for path in written:
        print(f"  {path}")
    return 0


__all__ = [  # the evaluation's public names, for ``from trainer.evaluate import ...``
    "DQNPolicy",
    "EpisodeResult",
    "EvalOptions",
    "OraclePolicy",
    "Policy",
    "Run",
    "RunError",
    "connect",
    "evaluate",
    "format_table",
    "load_run",
    "main",
    "parse_args",
    "resolve_env_config",
    "summarize",
]


if __name__ == "__main__":
    raise SystemExit(main())
