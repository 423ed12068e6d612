#!/bin/sh
# Issue 30's long runs on the local model, one after the other, each resumable: a rerun of this
# script continues where the last one stopped (every answer and every finished run is kept), so a
# session that ends part-way loses at most the call or checkpoint in flight. Run it from a
# worktree pinned for the runs, so that later work cannot change them midway:
#   git worktree add --detach /work/pins/prompts-local HEAD
#   cd /work/pins/prompts-local && nohup sh scripts/local_llm_runs.sh >> runs/local_llm_runs.log 2>&1 &
# 1. RESULTS.md Q3 without RL: make bench-prompt-variants (3 variants x 1,000 states, the model
#    constrained; record runs/bench/prompt_variants/, figures results/prompt_variants/);
# 2. BENCHMARKS.md part 3: make bench-local-llm (record runs/bench/local_llm/);
# 3. RESULTS.md Q3 with RL: studies/prompts_local.toml (9 rl+async runs and their evaluations),
#    with the local model on LLM_PORT (default 8080), its report exported into results/.
# Hours of both cores (BENCHMARKS.md part 3 gives the estimate). No timing benchmark should be
# taken while this runs; pause it with sh scripts/pause_long_runs.sh STOP, continue with CONT.
# A step whose result is published (benchmarks/results/*.json) while its record is not in this
# checkout is skipped: a new machine does not redo it. Needs make llm-server's build.
set -eu
cd "$(dirname "$0")/.."
py=.venv/bin/python
llm_py=.venv-llm/bin/python
[ -x "$py" ] || { echo "no .venv: run make .venv/.installed first" >&2; exit 1; }
[ -x "$llm_py" ] || { echo "no .venv-llm: run make llm-tool first" >&2; exit 1; }
step() { echo "== $(date -u '+%Y-%m-%d %H:%M:%S UTC') $*"; }
failed=0

if [ -f benchmarks/results/prompt_variants.json ] && [ ! -d runs/bench/prompt_variants ]; then
    step "bench-prompt-variants: published, its record not in this checkout: skipped"
else
    step "bench-prompt-variants"
    "$py" -m benchmarks.prompt_variants || { failed=1; echo "bench-prompt-variants failed: rerun"; }
fi

if [ -f benchmarks/results/local_llm.json ] && [ ! -d runs/bench/local_llm ]; then
    step "bench-local-llm: published, its record not in this checkout: skipped"
else
    step "bench-local-llm"
    "$py" -m benchmarks.local_llm || { failed=1; echo "bench-local-llm failed: rerun"; }
fi

if [ -f results/prompts_local-report.md ] && [ ! -d runs/studies/prompts_local ]; then
    step "prompts_local study: published in results/, its runs not in this checkout: skipped"
    exit "$failed"
fi
port=${LLM_PORT:-8080}
step "studies/prompts_local.toml (the local model on port $port)"
# OpenMP's threads sleep when idle instead of spinning (the trainer shares the two cores; measured
# 2026-12-25 beside a running evaluation: 6.6 against 7.9 CPU-s a call, the same wall time).
OMP_WAIT_POLICY=PASSIVE "$llm_py" scripts/llm_server.py --port "$port" --threads 2 \
    > runs/llm-server-prompts_local.log 2>&1 &
server=$!
trap 'kill "$server" 2>/dev/null; wait "$server" 2>/dev/null || true' EXIT
trap 'exit 143' INT TERM
i=0
until "$py" -c "import urllib.request as u; u.urlopen('http://127.0.0.1:$port/v1/models', timeout=2)" \
    2>/dev/null; do
    i=$((i + 1))
    kill -0 "$server" 2>/dev/null && [ "$i" -lt 120 ] ||
        { echo "the local model did not start: runs/llm-server-prompts_local.log" >&2; exit 1; }
    sleep 1
done
OPENAI_BASE_URL=http://127.0.0.1:$port/v1 OPENAI_API_KEY=not-needed ORACLE_OPENAI_MODEL=smollm2 \
    ORACLE_LLM_STRUCTURED=json_object \
    "$py" -m trainer.study studies/prompts_local.toml --parallel 1 --refresh 300 \
    --export results/ || { failed=1; echo "the prompts_local study failed: rerun to resume it"; }
step "done"
exit "$failed"
