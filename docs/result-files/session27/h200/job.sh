#!/bin/bash
# Session 26's GPU job (issue 12): the default-preset HCLM update with push_maps batch and
# needed, timed on the same GPU; then a short default-preset HCLM run (oracle option, needed
# push maps) for the loop's real rates and train/bootstrap_push_fraction.
# Started detached (setsid) from the repo root; everything small lands in /tmp/g26.
R=/tmp/g26; mkdir -p $R/work
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python3 -c \
  'import jax, mujoco, flax; print("jax", jax.__version__, "mujoco", mujoco.__version__, "flax", flax.__version__, jax.devices())'; nproc; } > $R/machine.txt 2>&1
log "machine: $(tr '\n' ' ' < $R/machine.txt)"
log "start bench_hclm"
timeout -k 10 480 python3 -m experiments.bench --what train --presets default \
  --algorithms hclm --online-rotations touched --push-maps needed,batch --act-chunks preset \
  --iters 20 --out $R/bench_hclm.jsonl > $R/bench_hclm.log 2>&1
log "end bench_hclm rc=$?"
log "start hclm_run"
(cd $R/work && timeout -k 10 720 python3 -m experiments.train --task cluttered-place-red-in-green \
  --preset default --options oracle --epochs 2 --set train.hrl.push_maps=needed \
  --set train.hrl.test_episodes=64 \
  --run-dir cprg-hclm-default-oracle --time-budget 10 --no-progress) > $R/hclm_run.log 2>&1
log "end hclm_run rc=$?"
mkdir -p $R/runs; for f in results.json metrics.jsonl learning_curve.png; do
  cp $R/work/cprg-hclm-default-oracle/$f $R/runs/ 2>/dev/null; done
log "DONE"
touch $R/DONE
