#!/bin/sh
# The project's long measurements, one after the other, each resumable: a rerun of this script
# continues where the last one stopped (finished runs and phases are skipped), so a session that
# ends part-way loses at most a checkpoint's worth of steps. Hours of both cores in all:
#   nohup sh scripts/long_runs.sh >> runs/long_runs.log 2>&1 &
# 1. RESULTS.md Q1/Q2: the thesis study (19 runs), then its report copied into results/;
# 2. BENCHMARKS.md: make bench-calls (100,000 DQN steps in async mode against the assertive
#    prompt-reading fake Claude at 1.5 s, 1,000 calls), its JSON in benchmarks/results/;
# 3. RESULTS.md, issue 15's rows: the async-teacher study (6 runs), its report into results/.
# No timing benchmark should be taken while this runs: it keeps both cores busy.
set -eu
cd "$(dirname "$0")/.."
py=.venv/bin/python
[ -x "$py" ] || { echo "no .venv: run make .venv/.installed first" >&2; exit 1; }
step() { echo "== $(date -u '+%Y-%m-%d %H:%M:%S UTC') $*"; }

step "thesis study"
"$py" -m trainer.study studies/thesis.toml --refresh 300 --export results/

step "bench-calls"
"$py" -m benchmarks.async_teacher

step "async-teacher study"
"$py" -m trainer.study studies/async_teacher.toml --refresh 300 --export results/
step "done"
