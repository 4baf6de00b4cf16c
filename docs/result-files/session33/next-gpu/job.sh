#!/bin/bash
# The next GPU lease's job (issue 12's open parts, prepared in session 33). Run from the
# repository root with the wheels on PYTHONPATH, detached (setsid), as sessions 30-33 did; poll
# with `cat /tmp/gn/job.log; tail -n 3 /tmp/gn/*.log; tar czf $OUT/gn.tgz -C /tmp gn`.
# (1) Two-stream BC at the default preset on block-stacking with GPU memory PREALLOCATED (JAX's
#     default; every job since session 20 set XLA_PYTHON_CLIENT_PREALLOCATE=false, needed only
#     when processes shared the GPU). Session 25's run ran 16.4-17.4 updates/s until its first
#     validation and 10.2-12.7 after it, which puts two-stream BC's protocol at 10.15 min against
#     issue 12's 10; whether the allocator is the cause is what this run tells (read the
#     "updates/s" lines before and after "validating").
# (2) HCLM on cluttered-block-stacking with that BC option (not the oracle) at the default
#     preset (0.11 updates per world-step on the long-horizon tasks since session 33): a BC
#     option's episode lengths and whether HCLM learns with it, against session 33's 84 of 100
#     with the oracle option. Its budget is what the lease has left.
R=/tmp/gn; W=/tmp/wn; mkdir -p $R $W
export PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
T0=$(date +%s)
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
nvidia-smi > $R/machine.txt 2>&1
# SM clock, temperature, power and utilisation every 10 s: a slowdown after BC's first
# validation that follows the clock would be the GPU's, not the code's.
nohup nvidia-smi --query-gpu=timestamp,clocks.sm,temperature.gpu,power.draw,utilization.gpu,memory.used \
  --format=csv -l 10 > $R/gpu_clocks.csv 2>&1 &
log "start bc two-stream block-stacking (preallocated)"
(cd $W && timeout -k 10 720 python3 -m experiments.train --task block-stacking --method two-stream \
  --preset default --run-dir bs-two-stream --time-budget 9 --no-progress) > $R/bc.log 2>&1
log "end bc rc=$?"
for f in results.json metrics.jsonl learning_curve.png; do cp $W/bs-two-stream/$f $R/bc.$f; done
left=$(( (1560 - ($(date +%s) - T0)) / 60 )); left=$(( left < 5 ? 5 : left ))
log "start hclm cluttered-block-stacking with the BC option, budget ${left} min"
(cd $W && timeout -k 10 $(( left * 60 + 120 )) python3 -m experiments.train \
  --task cluttered-block-stacking --preset default --option-checkpoint bs-two-stream \
  --run-dir cbs-hclm-bc --time-budget $left --no-progress) > $R/hclm.log 2>&1
log "end hclm rc=$?"
for f in results.json metrics.jsonl learning_curve.png; do cp $W/cbs-hclm-bc/$f $R/hclm.$f; done
touch $R/DONE
