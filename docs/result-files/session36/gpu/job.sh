#!/bin/bash
# Session 36's GPU job (session 34's next-gpu/job.sh with step (0) shortened, step (1b) dropped,
# BC given 13 min so that the full protocol's wall time is measured, not cut at 9 min).
# The next GPU lease's job (issue 12's open parts, prepared in session 33; session 34 added steps
# (0) and (1b), the BC update timed in blocks in a fresh process before and after the BC run).
# Run from the repository root with the wheels on PYTHONPATH, detached (setsid), as sessions 30-33 did; poll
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
#     with the oracle option. Its budget is what the lease has left: after steps (0) and (1b)
#     about 10 minutes, which after its compiles (about 6) gives the first epochs' training
#     episode lengths with a BC option (what the 0.11 projection assumes), not a test result.
#     A full HCLM run with a BC option needs a lease of its own (BC, then HCLM): drop (0) and
#     (1b) for that.
R=/tmp/gn; W=/tmp/wn; mkdir -p $R $W
export PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
T0=$(date +%s)
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
nvidia-smi > $R/machine.txt 2>&1
# SM clock, temperature, power and utilisation every 10 s: a slowdown after BC's first
# validation that follows the clock would be the GPU's, not the code's.
nohup nvidia-smi --query-gpu=timestamp,clocks.sm,temperature.gpu,power.draw,utilization.gpu,memory.used \
  --format=csv -l 10 > $R/gpu_clocks.csv 2>&1 &
# (0) The two-stream BC update of `--what train` in a fresh process on a GPU that has run
#     nothing yet, 5 blocks of 40 updates with the SM clock after each (then the Transporter's):
#     session 25's bench row (10.27/s) ran in a fresh process after a BC run, at the rate that
#     run had after its first validation.
log "start bc_rate (fresh GPU)"
BC_RATE_PROFILE=$R/profile_before timeout -k 10 150 python3 docs/result-files/session34/gpu/bc_rate.py \
  $R/bc_rate_before.jsonl two-stream:4:40 > $R/bc_rate_before.log 2>&1
log "end bc_rate rc=$?"
find $R -name '*.xplane.pb' -delete 2>/dev/null  # keep the small Perfetto traces only
log "start bc two-stream block-stacking (preallocated)"
(cd $W && timeout -k 10 900 python3 -m experiments.train --task block-stacking --method two-stream \
  --preset default --run-dir bs-two-stream --time-budget 13 --no-progress) > $R/bc.log 2>&1
log "end bc rc=$?"
for f in results.json metrics.jsonl learning_curve.png; do cp $W/bs-two-stream/$f $R/bc.$f; done
left=$(( (1380 - ($(date +%s) - T0)) / 60 )); left=$(( left < 5 ? 5 : left ))
log "start hclm cluttered-block-stacking with the BC option, budget ${left} min"
(cd $W && timeout -k 10 $(( left * 60 + 120 )) python3 -m experiments.train \
  --task cluttered-block-stacking --preset default --option-checkpoint bs-two-stream \
  --run-dir cbs-hclm-bc --time-budget $left --no-progress) > $R/hclm.log 2>&1
log "end hclm rc=$?"
for f in results.json metrics.jsonl learning_curve.png; do cp $W/cbs-hclm-bc/$f $R/hclm.$f; done
touch $R/DONE
