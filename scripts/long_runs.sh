#!/bin/sh
# The project's long measurements, one after the other, each resumable: a rerun of this script
# continues where the last one stopped (finished runs and phases are skipped), so a session that
# ends part-way loses at most a checkpoint's worth of steps. Hours of both cores in all:
#   nohup sh scripts/long_runs.sh >> runs/long_runs.log 2>&1 &
# 1. RESULTS.md Q1/Q2: the thesis study (19 runs), then its report copied into results/;
# 2. BENCHMARKS.md: make bench-calls (100,000 DQN steps in async mode against the assertive
#    prompt-reading fake Claude at 1.5 s, 1,000 calls, then its replay at 3x), its JSON in
#    benchmarks/results/ (skipped when it is published and its run is not in this checkout);
#    then make bench-what-if on its recorded steps;
# 3. RESULTS.md, issue 15's rows: the async-teacher study (6 runs), its report into results/.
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

failed=0
calls=runs/bench/async_teacher  # bench-calls's run: its steps, and result.json once done
if [ -f "$calls/result.json" ]; then
    step "bench-calls: done in this checkout ($calls/result.json): skipped"
elif [ ! -d "$calls" ] && [ -f benchmarks/results/async_teacher.json ] &&
    ! grep -q '"replay": "not finished"' benchmarks/results/async_teacher.json &&
    grep -q '"pace"' benchmarks/results/async_teacher.json; then
    # A new checkout: the result is published, its run is not here (1.5 h for the same kind of
    # figure). make bench-calls redoes it, and then what_if has recorded steps to run on. (A
    # result without "pace" is from before --pace, on the even pace: it is redone.)
    step "bench-calls: published in benchmarks/results/, its run not in this checkout: skipped"
else
    step "bench-calls"
    # Its training has the cores to itself (its wall time is reported); so has its replay,
    # which runs 3x faster than recorded and must keep up with the recorded clock.
    "$py" -m benchmarks.async_teacher || { failed=1; echo "bench-calls failed: rerun this script"; }
fi

what_if=runs/bench/async_teacher-what-if/result.json  # newer than the run it was made on
if [ "$failed" = 0 ] && [ -f "$calls/result.json" ] &&
    { [ ! -f "$what_if" ] || [ "$calls/result.json" -nt "$what_if" ]; }; then
    step "bench-what-if"
    "$py" -m benchmarks.async_teacher.what_if --json "$what_if" ||
        { failed=1; echo "what_if failed: rerun"; }
fi

step "async-teacher study"
"$py" -m trainer.study studies/async_teacher.toml --refresh 300 --export results/ ||
    { failed=1; echo "the async-teacher study failed: rerun to resume it"; }
step "done"
exit "$failed"
