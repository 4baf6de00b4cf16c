#!/bin/bash
# The next GPU lease's job (issue 12's open part, prepared in session 32): (1) the env benchmark
# at 64 and 100 worlds, which session 32's lease lost with its machine (bench_train interpolates
# those rates); (2) whether HCLM still learns on a long-horizon task at the update rate that
# fits 20 minutes: the default protocol on cluttered-block-stacking with the oracle option at
# 0.11 updates per world-step (`by_task`'s fit_updates_per_step at the step limit), against
# the oracle alone's 29 % (session 31). Results under /tmp/gn (no checkpoints); poll with
# `cat /tmp/gn/job.log; tar czf $OUT/gn.tgz -C /tmp gn`. Run from the repository root with the
# wheels on PYTHONPATH, detached (setsid), as sessions 30-32 did.
R=/tmp/gn; W=/tmp/wn; mkdir -p $R $W
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
nvidia-smi > $R/machine.txt 2>&1
log "start bench env 64,100"
timeout 240 python3 -m experiments.bench --what env --batch-sizes 64,100 --iters 3 \
  --out $R/env_64_100.jsonl > $R/bench_env.log 2>&1
log "end bench env rc=$?"
log "start hclm cluttered-block-stacking, oracle option, 0.11 updates per world-step"
timeout 1260 python3 -m experiments.train --task cluttered-block-stacking --preset default \
  --options oracle --set train.hrl.updates_per_step=0.11 --time-budget 18 --no-progress \
  --run-dir $W/cbs-hclm > $R/cbs-hclm.log 2>&1
log "end hclm rc=$?"
for f in results.json metrics.jsonl learning_curve.png; do cp $W/cbs-hclm/$f $R/cbs-hclm.$f; done
touch $R/DONE
