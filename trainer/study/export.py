"""What a results page commits of a study (``python -m trainer.study ... --export DIR``): its
report, CSVs and figures under the study's name, and its finished highway runs' models."""

from __future__ import annotations

import shutil
from pathlib import Path

from trainer.study.runner import Layout, run_done
from trainer.study.spec import Study


def export(study: Study, layout: Layout, dest: Path) -> list[Path]:
    """Copy what a results page commits into ``dest``: ``report.md`` (as
    ``<study>-report.md``), the CSVs, a ``[choice]``'s ``choice.json``, the figures, and every
    finished highway run's ``model.zip`` and ``config.json`` as ``models/<study>/<run>/`` (the
    layout ``trainer.evaluate`` reads, about 1 MB a run; under the study's name, as two studies
    may name their runs alike)."""
    dest.mkdir(parents=True, exist_ok=True)
    copied = []
    for name in ("report.md", "runs.csv", "costs.csv", "choice.json"):
        if (layout.out / name).is_file():
            target = dest / f"{study.name}-{name}"
            text = (layout.out / name).read_text(encoding="utf-8")
            # The figures are copied with the study's name in front.
            text = text.replace("](figures/", f"](figures/{study.name}-")
            # A report that differs only in when it was written is left as it is (a rerun that
            # changed nothing does not change a committed file).
            if not (target.is_file() and _same_but_when(target.read_text(encoding="utf-8"), text)):
                target.write_text(text)
            copied.append(target)
    for figure in sorted((layout.out / "figures").glob("*.png")):
        (dest / "figures").mkdir(exist_ok=True)
        target = dest / "figures" / f"{study.name}-{figure.name}"
        shutil.copyfile(figure, target)
        copied.append(target)
    for run in study.runs:
        source = layout.run_dir(run)
        if run.env != "highway" or not run_done(run, source):
            continue
        target = dest / "models" / study.name / run.name
        target.mkdir(parents=True, exist_ok=True)
        for name in ("model.zip", "config.json"):
            shutil.copyfile(source / name, target / name)
            copied.append(target / name)
    return copied


def _same_but_when(old: str, new: str) -> bool:
    """Whether two reports differ at most in their ``- written <when> on <where>`` line (so a
    rerun elsewhere that changes nothing keeps the first machine's name, which wrote it all)."""

    def kept(text: str) -> list[str]:
        return [line for line in text.splitlines() if not line.startswith("- written ")]

    return kept(old) == kept(new)
