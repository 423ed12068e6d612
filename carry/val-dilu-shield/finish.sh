#!/bin/sh
# After carry/val-dilu-shield/worker.sh: `sh carry/val-dilu-shield/finish.sh carry` copies each
# finished job's episodes (runs/val/<job>/episodes.csv) here, to be committed while the
# validation is unfinished; `sh carry/val-dilu-shield/finish.sh table`, once all 16 jobs are
# done, checks the unshielded ones against the study's choice.json (check_choice.py), tags
# them as study episode rows (results/teaching-validation-episodes.csv) and writes
# the table (results/teaching-validation-shield.md, .csv).
set -eu
cd "$(dirname "$0")/../.."
here=carry/val-dilu-shield
arms="llm placebo advice shield distill dqfd jsrl llm-dqfd-distill"
folder() {  # the finished folder of job $1: this machine's run, else the carried copy
  if [ -f runs/val/$1/results.csv ]; then echo runs/val/$1
  elif [ -f $here/$1/episodes.csv ]; then echo $here/$1
  else echo "job $1 is not done" >&2; return 1; fi
}
case "${1:-}" in
carry)
  for mode in shield noshield; do for arm in $arms; do
    job=$mode-$arm
    if [ -f runs/val/$job/results.csv ]; then
      mkdir -p $here/$job; cp runs/val/$job/episodes.csv $here/$job/episodes.csv
    fi
  done; done ;;
table)
  off=; on=
  for arm in $arms; do
    off="$off $(folder noshield-$arm)"; on="$on $(folder shield-$arm)"
  done
  py=.venv/bin/python
  $py $here/check_choice.py  # the unshielded jobs reproduce the study's validation
  $py -m trainer.study.shield_effect tag $off --setting val-dilu --no-shield --out runs/val/off.csv
  $py -m trainer.study.shield_effect tag $on --setting val-dilu --shield --with runs/val/off.csv \
    --out results/teaching-validation-episodes.csv
  $py -m trainer.study.shield_effect table results/teaching-validation-episodes.csv \
    --setting val-dilu --out results/teaching-validation-shield ;;
*) echo "usage: $0 carry|table" >&2; exit 2 ;;
esac
