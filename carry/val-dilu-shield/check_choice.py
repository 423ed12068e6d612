"""The unshielded jobs repeat the teaching study's validation: each run's success at speed
(trainer.study.composite, as the study's choice scored it) must equal
results/teaching-choice.json's score, and the teacher's mean speed its teacher_mean_speed.
Run from the repository root once noshield-llm is done; exits 1 on a mismatch."""

import json
import math
import sys
from collections import defaultdict
from pathlib import Path

from trainer.study.composite import SUCCESS_AT_SPEED, mark_success_at_speed, teacher_mean_speeds
from trainer.study.shield_effect import tag

jobs = {}  # a job done on this machine, else its carried copy
for root in (Path("carry/val-dilu-shield"), Path("runs/val")):
    jobs.update({d.name: d for d in root.glob("noshield-*") if (d / "episodes.csv").is_file()})
rows = tag(sorted(jobs.values()), env="highway", setting="val-dilu", shield=False)
choice = json.loads(Path("results/teaching-choice.json").read_text())
((_, teacher),) = teacher_mean_speeds([r for r in rows if r["arm"] == "llm"]).items()
bad = not math.isclose(teacher, choice["teacher_mean_speed"], rel_tol=1e-12)
print(f"teacher mean speed {teacher!r}, published {choice['teacher_mean_speed']!r}")
per = defaultdict(list)
for r in mark_success_at_speed(rows):
    if r["arm"] != "llm":
        per[(r["arm"], str(r["seed"]))].append(float(r[SUCCESS_AT_SPEED]))
for (arm, seed), values in sorted(per.items()):
    mine, published = sum(values) / len(values), choice["scores"][arm][seed]
    same = math.isclose(mine, published, abs_tol=1e-9)
    bad += not same
    print(f"{arm} s{seed}: {mine:.2f}, published {published:.2f}{'' if same else '  DIFFERENT'}")
sys.exit(1 if bad else 0)
