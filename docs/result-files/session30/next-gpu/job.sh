#!/bin/bash
# A ready GPU job for issue 12 (written in session 30, not yet run): the default preset's HCLM
# update at replay batches 8 and 16 (the same 8 samples per world-step), timed, with per-task
# projections, then the env benchmark at the worlds the default preset steps. Results as JSON
# lines under $OUT. Start detached (setsid) from the repository root with the wheels installed
# (PYTHONPATH=/tmp/site:$PWD) and poll with back-to-back calls, each copying $R to $OUT.
R=/tmp/g31; mkdir -p $R
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
log "start bench train"
python3 -m experiments.bench --what train --presets default --algorithms hclm \
  --online-rotations touched --push-maps needed --replay-batches preset,16 --act-chunks preset \
  --iters 20 --tasks cluttered --out $R/train.jsonl > $R/bench_train.log 2>&1
log "end bench train rc=$?"
log "start bench env"
python3 -m experiments.bench --what env --batch-sizes 1,64,256,1024 --iters 5 \
  --out $R/env.jsonl > $R/bench_env.log 2>&1
log "end bench env rc=$?"
touch $R/DONE
