"""Pack a study's resumable state for the next session's machine (``runs/`` does not survive).

    python scripts/carry_study.py runs/studies/teaching carry/teaching-study.tar.xz

Kept: every run's config, progress, Monitor CSVs, final model and, for a run not finished, its
newest checkpoint (model, replay buffer, shaping counts, random streams) and its
demonstrations; the evaluations' CSVs and Markdown; the study's JSON and CSV files. Left out:
the oracles' caches and logs (never carried: a new oracle answers afresh), TensorBoard logs,
older checkpoints, figures and videos. Pause the study first for a consistent state
(``sh scripts/pause_long_runs.sh STOP``, then ``CONT``): the pack is then what a power cut
would leave, which every part resumes from. Unpack with ``tar xJf PACK -C runs/studies``.
"""

from __future__ import annotations

import re
import sys
import tarfile
from pathlib import Path

KEEP_SUFFIXES = {".json", ".csv", ".md", ".npz", ".toml"}
CHECKPOINT = re.compile(r"(dqn|dqn_replay_buffer|oracle_stats|rng)_(\d+)_steps\.(zip|pkl|json)")


def kept(study: Path) -> list[Path]:
    files: list[Path] = []
    for path in sorted(study.rglob("*")):
        if not path.is_file():
            continue
        rel = path.relative_to(study)
        if rel.parts[0] == "oracles" or "tb" in rel.parts or "videos" in rel.parts:
            continue
        if rel.parts[0] == "runs" and len(rel.parts) > 2 and rel.parts[2] == "checkpoints":
            continue  # below: the newest checkpoint of an unfinished run only
        if path.suffix in KEEP_SUFFIXES or path.name == "model.zip" or path.suffix == ".log":
            files.append(path)
    for run in sorted((study / "runs").glob("*")):
        if (run / "model.zip").is_file() or not (run / "checkpoints").is_dir():
            continue
        found = [(int(m.group(2)), p) for p in (run / "checkpoints").iterdir()
                 if (m := CHECKPOINT.fullmatch(p.name))]  # fmt: skip
        if found:
            newest = max(steps for steps, _ in found)
            files += [p for steps, p in found if steps == newest]
    return files


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    study, pack = Path(argv[0]), Path(argv[1])
    if not (study / "runs").is_dir():
        print(f"{study} is not a study directory (no runs/)", file=sys.stderr)
        return 2
    pack.parent.mkdir(parents=True, exist_ok=True)
    files = kept(study)
    partial = pack.with_name(pack.name + ".partial")
    with tarfile.open(partial, "w:xz") as tar:
        for path in files:
            tar.add(path, arcname=str(Path(study.name) / path.relative_to(study)))
    partial.replace(pack)
    size = sum(p.stat().st_size for p in files)
    print(f"{pack}: {len(files)} files, {size / 1e6:.1f} MB before, "
          f"{pack.stat().st_size / 1e6:.1f} MB packed")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
