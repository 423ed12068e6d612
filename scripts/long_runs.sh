#!/bin/sh
# The project's long measurements, one after the other, each resumable: a rerun of this script
# continues where the last one stopped (finished runs and phases are skipped), so a session that
# ends part-way loses at most a checkpoint's worth of steps. Hours of both cores in all:
#   nohup sh scripts/long_runs.sh >> runs/long_runs.log 2>&1 &
# 1. RESULTS.md Q1/Q2: the thesis study (19 runs), then its report copied into results/;
# 2. BENCHMARKS.md: make bench-calls (100,000 DQN steps in async mode against the assertive
#    prompt-reading fake Claude at 1.5 s, 1,000 calls), its JSON in benchmarks/results/;
# 3. RESULTS.md, issue 15's rows: the async-teacher study (6 runs), its report into results/,
#    started beside bench-calls's last phase (its replay, on little CPU).
# No timing benchmark should be taken while this runs: it keeps both cores busy (pause it with
# sh scripts/pause_long_runs.sh STOP, continue with CONT).
set -eu
cd "$(dirname "$0")/.."
py=.venv/bin/python
[ -x "$py" ] || { echo "no .venv: run make .venv/.installed first" >&2; exit 1; }
step() { echo "== $(date -u '+%Y-%m-%d %H:%M:%S UTC') $*"; }

if [ -f results/thesis-report.md ] && [ ! -d runs/studies/thesis ]; then
    # A new checkout: the study's report is published (results/), its runs are not here, and
    # running it again is 8 hours for the same figures. Delete results/thesis-report.md to redo it.
    step "thesis study: published in results/, its runs not in this checkout: skipped"
else
    step "thesis study"
    "$py" -m trainer.study studies/thesis.toml --refresh 300 --export results/
fi

step "bench-calls"
"$py" -m benchmarks.async_teacher &
bench=$!
# Its training has the cores to itself (its wall time is reported); its last phase, the replay
# of the recorded requests at their recorded times against a fresh oracle (the chain without the
# distiller), takes as long on little CPU, so the async-teacher study starts beside it.
while kill -0 "$bench" 2>/dev/null && [ ! -d runs/bench/async_teacher/replay ]; do sleep 30; done

step "async-teacher study"
"$py" -m trainer.study studies/async_teacher.toml --refresh 300 --export results/ &
study=$!
failed=0
wait "$bench" || { failed=1; echo "bench-calls failed: rerun this script to resume it"; }
wait "$study" || { failed=1; echo "the async-teacher study failed: rerun to resume it"; }
step "done"
exit "$failed"
