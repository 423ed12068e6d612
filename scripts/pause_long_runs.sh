#!/bin/sh
# Pause or continue the long runs of scripts/long_runs.sh and scripts/local_llm_runs.sh (the
# studies, bench-calls, the local model's benchmarks and every
# process they started: trainers, oracles, fake teachers, the distiller), for a quiet box while a
# timing measurement or a fresh-clone `make test` runs:
#   sh scripts/pause_long_runs.sh STOP     ...     sh scripts/pause_long_runs.sh CONT
# A paused run loses nothing; the clocks of the measurements it makes run on while it is paused:
# bench-calls reports a pause apart from its wall time (paused_s) and its replay cuts it out (a
# pause of the replay itself moves its clock on: lateness.json paused_s);
# say so beside any other figure taken across one.
set -u
case "${1:-}" in STOP|CONT) ;; *) echo "usage: $0 STOP|CONT" >&2; exit 2 ;; esac
roots=$(pgrep -f "scripts/long_runs.sh|scripts/local_llm_runs.sh|trainer.study studies/|benchmarks.async_teacher|benchmarks.local_llm|benchmarks.prompt_variants" | grep -vx "$$")
[ -n "$roots" ] || { echo "no long runs"; exit 0; }
all="$roots"; frontier="$roots"
while [ -n "$frontier" ]; do
  next=""
  for pid in $frontier; do next="$next $(pgrep -P "$pid")"; done
  frontier=$(echo $next); all="$all $frontier"
done
all=$(echo $all | tr ' ' '\n' | sort -u | grep -vx "$$")
kill -"$1" $all 2>/dev/null
echo "$1: $(echo $all | wc -w) processes"
