"""Q3 without RL: does the prompt variant change a teacher's decision on the same states?

On one fixed set of states from real episodes (``--states``, default 1,000, of the LLM
benchmark's recipe: ``benchmarks.async_teacher.states.bootstrap_rows(n, seed)``, simulated once
into ``--workdir``), the teacher (default the local model, started here as ``make llm-server``
starts it) answers every state in each prompt variant (``full``, ``no_verification``,
``minimal``: the oracle's prompts, through its own ``openai`` link,
``benchmarks.local_llm.answers``), constrained to the five action names (``--mode
json_object``; at temperature 0, so each prompt has one answer). Then:

* each variant's **answer distribution**: the share of each action (and of answers not read),
  with a 95% percentile bootstrap interval over the states (``trainer.study.stats``);
* the **agreement between two variants**: the share of states, among those both answered, on
  which they chose the same action, with its interval; a difference of the prompt that changes
  nothing gives 100%;
* each variant's agreement with the heuristic on the same states, for scale.

The states are answered in blocks of ``--block`` states, each block in every variant before the
next (variant by variant within it: a server that caches the prompt's common prefix reuses the
system part), so that a stopped run (``--minutes``) leaves comparable variants; every answer is
appended to ``<workdir>/answers.jsonl`` as it comes, and a rerun asks only what is missing::

    .venv/bin/python -m benchmarks.prompt_variants --minutes 50    # starts the local model

(``make bench-prompt-variants``; ``--llm-url`` asks a server already running instead).

Writes ``<out>/prompt_variants.csv`` (one row per variant and action share, and per pair of
variants) and ``<out>/prompt_variants.png``, and ``benchmarks/results/prompt_variants.json``.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks._record import Record
from benchmarks._util import publish
from benchmarks.local_llm.answers import (
    FIELDS,
    HEURISTIC,
    Endpoint,
    Job,
    answers,
    run_endpoint,
    run_heuristic,
)
from benchmarks.local_llm.figures import pct, share
from benchmarks.local_llm.servers import FAKES, LLM_URL, LOCAL, THREADS, endpoints, progress
from benchmarks.local_llm.states import state_set
from benchmarks.prompt_teacher.states import read
from oracle_service.contract.schemas import ACTION_NAMES, PROMPT_VARIANTS
from oracle_service.links.llm import LLMOptions
from oracle_service.links.structured import STRUCTURED_MODES

NONE = "none"  # an answer the link could not read
STATES = "training"


def variant_figures(
    by_variant: dict[str, dict[int, str | None]], heuristic: dict[int, str]
) -> dict[str, Any]:
    """The distribution of each variant's answers and the agreement of each pair, from
    ``variant -> state index -> action`` (None: not read); only the states every variant has
    answered count, so that the variants are compared on the same states."""
    common = sorted(set.intersection(*(set(a) for a in by_variant.values())))
    out: dict[str, Any] = {"states": len(common), "variants": {}, "pairs": []}
    for variant, given in by_variant.items():
        actions = [given[i] for i in common]
        out["variants"][variant] = {
            "distribution": {
                name: share([(a or NONE) == name for a in actions])
                for name in (*ACTION_NAMES, NONE)
            },
            "read": share([a is not None for a in actions]),
            "agreement_with_heuristic": share([given[i] == heuristic.get(i) for i in common]),
        }
    for a, b in itertools.combinations(by_variant, 2):
        both = [i for i in common if by_variant[a][i] is not None and by_variant[b][i] is not None]
        same = [by_variant[a][i] == by_variant[b][i] for i in both]
        out["pairs"].append({"a": a, "b": b, "states": len(both), "agreement": share(same)})
    return out


def write_csv(figures: dict[str, Any], path: Path) -> Path:
    """One row per variant's action share and per pair's agreement, with intervals."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["figure", "variant", "of", "states", "point", "low", "high"])
        for variant, v in figures["variants"].items():
            for action, x in v["distribution"].items():
                w.writerow(["share", variant, action, figures["states"], x["point"], x["low"],
                            x["high"]])  # fmt: skip
            x = v["agreement_with_heuristic"]
            w.writerow(["agreement", variant, HEURISTIC, figures["states"], x["point"], x["low"],
                        x["high"]])  # fmt: skip
        for p in figures["pairs"]:
            x = p["agreement"]
            w.writerow(["agreement", p["a"], p["b"], p["states"], x["point"], x["low"],
                        x["high"]])  # fmt: skip
    return path


def _bars(ax: Any, values: Sequence[dict[str, Any]], x: Sequence[float], **kw: Any) -> None:
    """Bars of :func:`~benchmarks.local_llm.figures.interval` values with their intervals."""
    points = [v["point"] or 0.0 for v in values]
    pairs = list(zip(points, values, strict=True))
    low = [p - (p if v["low"] is None else v["low"]) for p, v in pairs]
    high = [(p if v["high"] is None else v["high"]) - p for p, v in pairs]
    ax.bar(x, points, yerr=[low, high], capsize=2, **kw)


def write_figure(figures: dict[str, Any], path: Path, title: str) -> Path:
    """Left: each variant's action shares; right: each pair's agreement (95% intervals)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = list(figures["variants"])
    labels = [*ACTION_NAMES, NONE]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4), width_ratios=[3, 1.4])
    width = 0.8 / max(len(variants), 1)
    for k, variant in enumerate(variants):
        shares = [figures["variants"][variant]["distribution"][a] for a in labels]
        _bars(left, shares, [i + k * width for i in range(len(labels))], width=width,
              label=variant)  # fmt: skip
    left.set_xticks([i + width * (len(variants) - 1) / 2 for i in range(len(labels))], labels)
    left.set_ylabel("share of answers")
    left.set_ylim(0, 1)
    left.legend()
    left.set_title(f"answers on {figures['states']} states")
    pairs = figures["pairs"]
    _bars(right, [p["agreement"] for p in pairs], range(len(pairs)), color="grey")
    right.set_xticks(range(len(pairs)), [f"{p['a']}\nvs {p['b']}" for p in pairs], fontsize=8)
    right.set_ylim(0, 1)
    right.set_title("same action")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def headline(result: dict[str, Any]) -> str:
    f = result["figures"]
    lines = [f"{result['teacher']} ({result['mode']}) on {f['states']} common states"]
    for variant, v in f["variants"].items():
        top = max(ACTION_NAMES, key=lambda a: v["distribution"][a]["point"] or 0.0)
        lines.append(f"  {variant:16s} read {pct(v['read'])}; most often {top} "
                     f"{pct(v['distribution'][top])}; = heuristic "
                     f"{pct(v['agreement_with_heuristic'])}")  # fmt: skip
    for p in f["pairs"]:
        lines.append(f"  {p['a']} vs {p['b']}: same action on {pct(p['agreement'])} of "
                     f"{p['states']}")  # fmt: skip
    return "\n".join(lines)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add = parser.add_argument
    add("--teacher", default=LOCAL, choices=(LOCAL, *FAKES), help="who answers")
    add(
        "--llm-url",
        default=None,
        help=f"a running local model's /v1 URL (make llm-server: "
        f"{LLM_URL}); default: start one here, {THREADS} threads",
    )
    add("--llm-model", default=None, help="model name to send (default: the server's first)")
    add("--mode", default="json_object", choices=STRUCTURED_MODES, help="ORACLE_LLM_STRUCTURED")
    add("--variants", default=",".join(PROMPT_VARIANTS), help="prompt variants compared")
    add("--states", type=int, default=1000, help="states from real episodes (at least 1,000)")
    add("--seed", type=int, default=0, help="of the states")
    add("--states-from", type=Path, default=None, help="a states file instead (the first --states)")
    add("--block", type=int, default=100, help="states answered in every variant in turn")
    add("--max-tokens", type=int, default=300, help="ORACLE_LLM_MAX_TOKENS (the oracle's)")
    add("--timeout", type=float, default=30.0, help="[s] per request (ORACLE_LLM_TIMEOUT)")
    add("--workdir", type=Path, default=Path("runs/bench/prompt_variants"))
    add("--out", type=Path, default=Path("results/prompt_variants"), help="CSV and figure")
    add("--minutes", type=float, default=1e9, help="start nothing new after this long")
    add("--tag", default="", help="save as prompt_variants-TAG.json")
    args = parser.parse_args(argv)
    args.variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in args.variants if v not in PROMPT_VARIANTS]
    if bad or len(args.variants) < 2 or len(set(args.variants)) != len(args.variants):
        parser.error(f"--variants: two or more distinct of {', '.join(PROMPT_VARIANTS)}")
    if args.states < 1 or args.block < 1:
        parser.error("--states and --block must be at least 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    deadline = time.monotonic() + 60.0 * args.minutes
    record = Record(args.workdir / "answers.jsonl", FIELDS)
    options = LLMOptions(max_tokens=args.max_tokens, timeout=args.timeout)
    try:
        if args.states_from is not None:
            source, bodies = f"{args.states_from}", read(args.states_from)[: args.states]
        else:
            source, bodies = state_set(STATES, args.states, args.seed, args.workdir)
        run_heuristic(Job(STATES, bodies, HEURISTIC, "-"), record, progress)
        with endpoints([args.teacher], args.llm_url, args.llm_model, args.workdir) as servers:
            endpoint = servers[args.teacher]
            _answer(args, bodies, endpoint, record, options, deadline)
        model = endpoint.model
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    def actions(teacher: str, mode: str, variant: str = "full") -> dict[int, str | None]:
        job = Job(STATES, bodies, teacher, mode, variant)
        return {item["index"]: item["action"] for item in answers(record, job)}

    heuristic = {i: a for i, a in actions(HEURISTIC, "-").items() if a is not None}
    by_variant = {v: actions(args.teacher, args.mode, v) for v in args.variants}
    figures = variant_figures(by_variant, heuristic)
    title = f"{args.teacher} teacher ({model}, {args.mode}): the prompt variants"
    written = [write_csv(figures, args.out / "prompt_variants.csv")]
    if figures["states"]:
        written.append(write_figure(figures, args.out / "prompt_variants.png", title))
    result = {
        "teacher": args.teacher, "model": model, "mode": args.mode, "states_source": source,
        "states_asked": len(bodies), "figures": figures, "written": [str(p) for p in written],
    }  # fmt: skip
    publish(f"prompt_variants-{args.tag}" if args.tag else "prompt_variants", result,
            headline(result))  # fmt: skip
    return 0


def _answer(args: argparse.Namespace, bodies: Sequence[Any], endpoint: Endpoint, record: Record,
            options: LLMOptions, deadline: float) -> None:  # fmt: skip
    for start in range(0, len(bodies), args.block):
        block = range(start, min(start + args.block, len(bodies)))
        for variant in args.variants:
            job = Job(STATES, bodies, args.teacher, args.mode, variant)
            run_endpoint(job, endpoint, record, progress, options=options, indices=block,
                         deadline=deadline)  # fmt: skip
        if time.monotonic() > deadline:
            progress(f"--minutes {args.minutes:g} spent: rerun the same command to go on")
            return


if __name__ == "__main__":
    raise SystemExit(main())
