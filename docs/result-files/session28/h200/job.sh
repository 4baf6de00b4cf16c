#!/bin/bash
# Session 28's GPU job (issue 13, Table V on the pile, cpu preset, no CLIP): RoManNet (all RL)
# and RoManNet-demo (RoManNet's GR-ConvNet pick/place by BC: .gpusnap28/prg-romannet-bc, this
# CPU's option) trained on the pile with session 23's HCLM pile protocol (epoch 1 under a
# 1-minute budget, then --resume for epoch 2), each then evaluated at 6..16 grey cubes on the
# 100 test seeds, 100 worlds at once. The two chains run side by side on the one GPU.
# Started detached (setsid) from the repo root; everything small lands in /tmp/g28.
R=/tmp/g28; mkdir -p $R/work $R/eval
export XLA_PYTHON_CLIENT_PREALLOCATE=false XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
T=cluttered-place-red-in-green
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python3 -c \
  'import jax, mujoco, flax; print("jax", jax.__version__, "mujoco", mujoco.__version__, "flax", flax.__version__, jax.devices())'; nproc; cat .gpusnap28/commit.txt; } > $R/machine.txt 2>&1
log "machine: $(tr '\n' ' ' < $R/machine.txt)"
chain() {  # NAME METHOD [TRAIN ARGS...]: train on the pile (2 epochs), then evaluate 6..16
  local name=$1 method=$2; shift 2
  for extra in "" "--resume"; do
    log "start $name train $extra"
    python3 -m experiments.train --task $T --method $method --preset cpu "$@" \
      --set task.clutter.layout=pile --time-budget 1 --test-episodes 1 $extra \
      --run-dir $R/work/$name --no-progress >> $R/$name.train.log 2>&1
    log "end $name train $extra rc=$?"
  done
  cp $R/work/$name/results.json $R/eval/$name.results.json 2>/dev/null
  cp $R/work/$name/metrics.jsonl $R/eval/$name.metrics.jsonl 2>/dev/null
  for ks in "6 8 10" "12 14 16"; do  # three evaluations at a time (compiles overlap)
    for k in $ks; do
      ( log "start $name eval $k"
        XLA_PYTHON_CLIENT_MEM_FRACTION=0.12 python3 -m experiments.evaluate --task $T \
          --checkpoint $R/work/$name --episodes 100 --n-additional $k --batch-size 100 \
          --out $R/eval/$name-pile-$k.json > $R/$name.eval$k.log 2>&1
        log "end $name eval $k rc=$?" ) &
    done
    wait
  done
}
chain cprg-romannet-pile romannet &
chain cprg-romannet-demo-pile romannet-demo --option-checkpoint .gpusnap28/prg-romannet-bc \
  --set compare_pick_place_only=false &
wait
log "DONE"
touch $R/DONE
