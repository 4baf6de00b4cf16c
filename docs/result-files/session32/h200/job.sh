#!/bin/bash
# Session 32's GPU job (issue 12): the paper's full default-preset HCLM protocol (20 epochs x
# 100 episodes, 100 validation episodes per epoch, 100 test) on cluttered-block-insertion with the
# oracle pick&place option, measured beside the projection; then the HCLM update at replay batch
# 16; then the servoed oracles of the two hardest cluttered tasks. Results under /tmp/g32 (no
# checkpoints), copied to $OUT by poll.sh. Run from the repository root with the wheels on
# PYTHONPATH.
R=/tmp/g32; W=/tmp/w32; mkdir -p $R $W
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
nvidia-smi > $R/machine.txt 2>&1; python3 -c 'import jax, mujoco; print(jax.__version__, mujoco.__version__, jax.devices())' >> $R/machine.txt 2>&1
git rev-parse HEAD >> $R/machine.txt 2>/dev/null; cat .gpusnap32/commit.txt >> $R/machine.txt 2>/dev/null
copy() { for f in results.json metrics.jsonl learning_curve.png; do cp $W/$1/$f $R/$1.$f 2>/dev/null; done; }
log "start hclm cluttered-block-insertion default oracle (full protocol)"
timeout 1140 python3 -m experiments.train --task cluttered-block-insertion --preset default --options oracle \
  --time-budget 17 --no-progress --run-dir $W/cbi-hclm > $R/cbi-hclm.log 2>&1
log "end hclm rc=$?"; copy cbi-hclm
log "start bench env 64,100"
timeout 300 python3 -m experiments.bench --what env --batch-sizes 64,100 --iters 3 \
  --out $R/env_64_100.jsonl > $R/bench_env_64_100.log 2>&1
log "end bench env rc=$?"
log "start rb16"
timeout 300 python3 .gpusnap32/rb16.py 16 > $R/rb16.jsonl 2> $R/rb16.log
log "end rb16 rc=$?"
log "start rb8"
timeout 240 python3 .gpusnap32/rb16.py 8 > $R/rb8.jsonl 2> $R/rb8.log
log "end rb8 rc=$?"
log "start servoed oracles"
for t in cluttered-block-stacking cluttered-stack-block-pyramid; do
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.4 timeout 300 python3 -m experiments.bench --what oracle --tasks $t \
    --episodes 100 --batch-size 100 --set env.primitive.kinematic_moves=false \
    --out $R/servoed_$t.jsonl > $R/servoed_$t.log 2>&1 &
done
wait
log "end servoed oracles"
touch $R/DONE
