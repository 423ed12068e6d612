#!/bin/sh
# One worker of issue 26's validation with the shield, added after the study's choice: every
# screening run of studies/teaching.toml and the teacher on the choice's 50 DiLu validation
# episodes (seeds 1,300,000..), with the shield and, for the paired difference, again without
# it. Run two, one per core, from the repository root, beside an oracle on port 8000:
#   ORACLE_CACHE_DIR=runs/oracle-cache-val .venv/bin/python -m oracle_service --port 8000 &
#   for i in 1 2; do nohup sh carry/val-dilu-shield/worker.sh >> runs/val/worker$i.log 2>&1 & done
# A job (shield-<arm>, noshield-<arm>) is done when its folder under runs/val/ holds
# results.csv, or its episodes are carried in carry/val-dilu-shield/<job>/; claimed by a mkdir
# lock (runs/val/locks/<job>: remove the locks of unfinished jobs after a stop).
# Then sh carry/val-dilu-shield/finish.sh writes the table.
cd "$(dirname "$0")/../.."
for mode in shield noshield; do
for arm in llm placebo advice shield distill dqfd jsrl llm-dqfd-distill; do
  job=$mode-$arm; out=runs/val/$job
  [ -f $out/results.csv ] && continue
  [ -f carry/val-dilu-shield/$job/episodes.csv ] && continue
  mkdir -p runs/val/locks; mkdir runs/val/locks/$job 2>/dev/null || continue
  rm -rf $out
  if [ $arm = llm ]; then pol=llm,rl+llm; else pol=rl+$(echo $arm | tr - +); fi  # the arm's policy
  flag=; [ $mode = shield ] && flag=--shield
  echo "$(date -u +%T) start $job"
  OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/python -m trainer.evaluate \
    --runs results/models/teaching/highway-rl-$arm-s0 results/models/teaching/highway-rl-$arm-s1 \
    results/models/teaching/highway-rl-$arm-s2 \
    --policies $pol $flag --preset dilu --episodes 50 --seed0 1300000 --videos 0 \
    --oracle-url http://127.0.0.1:8000 --out $out > runs/val/$job.log 2>&1
  echo "$(date -u +%T) end $job rc=$?"
done; done
