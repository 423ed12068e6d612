"""The run's result as text and as a plot of who answered, window by window."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from benchmarks.llm_calls.tally import SOURCES

COLOURS = dict(zip(SOURCES, ("tab:gray", "tab:green", "tab:olive", "tab:red"), strict=True))


def plot(r: dict[str, Any], path: Path) -> Path:
    """Who answered, window by window, and the LLM calls each window made."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    windows = r["windows"]
    labels = [w["steps"] for w in windows]
    fig, (ax, calls) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True,
                                    gridspec_kw={"height_ratios": [3, 1]})  # fmt: skip
    bottom = [0.0] * len(windows)
    for kind, colour in COLOURS.items():
        share = [100 * w.get(kind, 0.0) for w in windows]
        ax.bar(labels, share, bottom=bottom, color=colour, label=kind)
        bottom = [b + v for b, v in zip(bottom, share, strict=True)]
    ax.set_ylabel("share of the window's steps [%]")
    ax.set_ylim(0, 100)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(
        f"cache → surrogate → LLM: {r['llm_calls']} LLM calls for {r['steps']:,} steps; "
        f"agreement with the LLM {r['agreement_llm']:.3f}",
        fontsize=9,
    )
    calls.bar(labels, [w["llm_calls"] for w in windows], color="tab:red")
    calls.set_ylabel("LLM calls")
    calls.set_xlabel("training steps")
    plt.setp(calls.get_xticklabels(), rotation=30, ha="right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def report(r: dict[str, Any]) -> None:
    if "steps" not in r:
        return
    n = r["timesteps"]
    print(f"\n{r['steps']} training steps (of {n}); LLM: fake Claude, {r['args']['latency']} s, "
          f"{float(r['args']['noise']):.0%} of prompts answered otherwise")  # fmt: skip
    print(f"  LLM calls, cache → surrogate → LLM : {r['llm_calls']} ({r['bootstrap_calls']} "
          f"bootstrap labels + {r['llm_calls_in_training']} in training)")  # fmt: skip
    print(f"  LLM calls, one per step            : {n} (measured {r['baseline_calls']} "
          f"over {r['baseline_steps']} steps)")  # fmt: skip
    print(f"  figure: calls per {n} steps         : {r['llm_calls']} "
          f"({r['llm_calls'] / n:.2%} of the baseline's; target <= 1000)")  # fmt: skip
    share = {k: v / max(r["steps"], 1) for k, v in r["sources"].items()}
    print("  answered by: " + ", ".join(f"{k} {v:.1%}" for k, v in sorted(share.items())))
    print(f"  agreement with the LLM on the {r['not_asked']} steps it was not asked: "
          f"{r['agreement_llm']:.3f} (ceiling {r['noise_ceiling']:.2f}: the noise is unlearnable); "
          f"confident surrogate answers alone: {r['agreement_llm_confident']:.3f}")  # fmt: skip
    print(f"  agreement with the noise-free heuristic there: {r['agreement_heuristic']:.3f}")
    print(
        f"  training wall time: {r['wall_seconds']:.0f} s (+ {r['bootstrap_seconds']:.0f} s "
        f"bootstrap) vs {r['baseline_wall_extrapolated']:.0f} s extrapolated for one call "
        f"per step ({r['baseline_rate']:.2f} steps/s over {r['baseline_steps']} steps)"
    )
    print(f"  unregistered prompts at the fake: {r['unregistered_prompts']} (must be 0)")
    for w in r["windows"]:
        print("   ", json.dumps({k: round(v, 3) if isinstance(v, float) else v
                                 for k, v in w.items()}))  # fmt: skip
