#!/bin/bash
# Session 33's GPU job (issue 12): HCLM on cluttered-block-stacking at the update rate that fits
# 20 minutes (0.11 updates per world-step), oracle option, default protocol; then the env bench
# at 64 and 100 worlds. Results under /tmp/gn (no checkpoints).
R=/tmp/gn; W=/tmp/wn; mkdir -p $R $W
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
nvidia-smi > $R/machine.txt 2>&1
log "start hclm cluttered-block-stacking, oracle option, 0.11 updates per world-step"
timeout 1200 python3 -m experiments.train --task cluttered-block-stacking --preset default \
  --options oracle --set train.hrl.updates_per_step=0.11 --time-budget 16 --no-progress \
  --run-dir $W/cbs-hclm > $R/cbs-hclm.log 2>&1
log "end hclm rc=$?"
for f in results.json metrics.jsonl learning_curve.png; do cp $W/cbs-hclm/$f $R/cbs-hclm.$f; done
log "start bench env 64,100"
timeout 240 python3 -m experiments.bench --what env --batch-sizes 64,100 --iters 3 \
  --out $R/env_64_100.jsonl > $R/bench_env.log 2>&1
log "end bench env rc=$?"
touch $R/DONE
