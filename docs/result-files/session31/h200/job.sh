#!/bin/bash
# Session 31's GPU job (issue 12 item 4): the env benchmark with kinematic moves (the new
# default) at 1-4096 worlds and with the servoed moves at 4096 (same machine), then the twelve
# oracles at batch 100 on the 100 test seeds with kinematic moves. Results under /tmp/g31,
# copied to $OUT by poll.sh. Run from the repository root with the wheels on PYTHONPATH.
R=/tmp/g31; mkdir -p $R
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
nvidia-smi > $R/machine.txt 2>&1; python3 -c 'import jax, mujoco; print(jax.__version__, mujoco.__version__, jax.devices())' >> $R/machine.txt 2>&1
log "start bench env (kinematic)"
python3 -m experiments.bench --what env --batch-sizes 1,256,4096 --iters 3 \
  --out $R/env_kinematic.jsonl > $R/bench_env_kinematic.log 2>&1
log "end bench env (kinematic) rc=$?"
log "start bench env (servoed)"
python3 -m experiments.bench --what env --batch-sizes 4096 --iters 3 \
  --set env.primitive.kinematic_moves=false --out $R/env_servoed.jsonl > $R/bench_env_servoed.log 2>&1
log "end bench env (servoed) rc=$?"
log "start oracles"
o() { XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 python3 -m experiments.bench --what oracle --tasks $2 \
      --episodes 100 --batch-size 100 --out $R/oracle_$1.jsonl > $R/oracle_$1.log 2>&1; log "end oracles $1 rc=$?"; }
o a cluttered-stack-block-pyramid,stack-block-pyramid,block-insertion,align-box-corner &
o b cluttered-packing-boxes,packing-boxes,place-red-in-green,cluttered-block-insertion &
o c cluttered-block-stacking,block-stacking,cluttered-place-red-in-green,cluttered-align-box-corner &
wait
touch $R/DONE
