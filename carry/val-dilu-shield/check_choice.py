"""The unshielded jobs repeat the teaching study's validation: each run's success at speed (no
collision, and a mean speed >= 0.9 x the teacher's over the same episodes) must equal
results/teaching-choice.json's score, and the teacher's mean speed its teacher_mean_speed.
Run from the repository root after every noshield-<arm> job is done; exits 1 on a mismatch."""

import csv
import json
import math
import re
import sys
from collections import defaultdict
from pathlib import Path

here = Path("carry/val-dilu-shield")
choice = json.loads(Path("results/teaching-choice.json").read_text())
rows = []
for job in sorted(here.glob("noshield-*")) + sorted(Path("runs/val").glob("noshield-*")):
    if (job / "episodes.csv").is_file():
        with (job / "episodes.csv").open(newline="") as f:
            rows += [r for r in csv.DictReader(f)]
seen = {(r["policy"], r["member"], r["seed"]): r for r in rows}  # carried and local: once each
rows = list(seen.values())
speeds = [float(r["mean_speed"]) for r in rows if r["policy"] == "llm"]
teacher = sum(speeds) / len(speeds)
bad = 0 if math.isclose(teacher, choice["teacher_mean_speed"], rel_tol=1e-12) else 1
print(f"teacher mean speed {teacher!r}, published {choice['teacher_mean_speed']!r}")
bar = 0.9 * teacher
per = defaultdict(list)
for r in rows:
    if r["policy"] != "llm":
        seed = re.search(r"-s(\d+)$", r["member"]).group(1)
        per[(r["policy"], seed)].append(r["success"] == "True" and float(r["mean_speed"]) >= bar)
for (policy, seed), flags in sorted(per.items()):
    mine, published = sum(flags) / len(flags), choice["scores"][policy][seed]
    same = math.isclose(mine, published, abs_tol=1e-9)
    bad += not same
    print(f"{policy} s{seed}: {mine:.2f}, published {published:.2f}{'' if same else '  DIFFERENT'}")
sys.exit(1 if bad else 0)
