#!/bin/bash
# Session 30's GPU job (issue 13 items 4 and 5), all cpu preset, no CLIP:
#  T: Table V, Pick&Place+Random push on the pile at 12, 14, 16 cubes (the CPU rows' option
#     /work/runs24/prg-two-stream, carried with its optimizer state zeroed; params identical);
#  B: RoManNet (all RL) on cluttered-block-insertion, session 23's 2-epoch protocol, then test;
#  A: 10 oracle block-insertion demos, RoManNet-bc 3000 updates, RoManNet-demo, then test;
#  C: two-stream option on the same demos (1000 updates), Pick&Place-only, +Random push, HCLM.
R=/tmp/g30; mkdir -p $R/work $R/eval
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
T=cluttered-block-insertion
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python3 -c \
  'import jax, mujoco, flax; print("jax", jax.__version__, "mujoco", mujoco.__version__, "flax", flax.__version__, jax.devices())'; nproc; cat .gpusnap30/commit.txt; } > $R/machine.txt 2>&1
log "machine: $(tr '\n' ' ' < $R/machine.txt)"
keep() { cp $R/work/$1/results.json $R/eval/$1.results.json 2>/dev/null; cp $R/work/$1/metrics.jsonl $R/eval/$1.metrics.jsonl 2>/dev/null; }
evaluate() {  # NAME CHECKPOINT [ARGS]: 100 test episodes on T, 100 at once
  local name=$1 ckpt=$2; shift 2
  log "start eval $name"
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.1 python3 -m experiments.evaluate --task $T --checkpoint $ckpt \
    --episodes 100 --batch-size 100 "$@" --out $R/eval/$name.json > $R/eval-$name.log 2>&1
  log "end eval $name rc=$?"
}
hrl() {  # NAME METHOD [TRAIN ARGS...]: 2 epochs on T, then the test
  local name=$1 method=$2; shift 2
  for extra in "" "--resume"; do
    log "start $name train $extra"
    XLA_PYTHON_CLIENT_MEM_FRACTION=0.15 python3 -m experiments.train --task $T --method $method \
      --preset cpu "$@" --time-budget 1 --test-episodes 1 $extra \
      --run-dir $R/work/$name --no-progress >> $R/$name.train.log 2>&1
    log "end $name train $extra rc=$?"
  done
  keep $name
  evaluate $name $R/work/$name
}
bc() {  # NAME METHOD STEPS: BC on clean block-insertion, 10 demos, 100-episode test
  log "start $1 bc"
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.15 python3 -m experiments.train --task block-insertion --method $2 \
    --preset cpu --data-dir $R/demos --rollout-batch-size 100 --steps $3 \
    --set compare_untrained=false --run-dir $R/work/$1 --no-progress > $R/$1.train.log 2>&1
  log "end $1 bc rc=$?"; keep $1
}
for k in 12 14 16; do
  ( log "start tab5 $k"
    XLA_PYTHON_CLIENT_MEM_FRACTION=0.1 python3 -m experiments.evaluate --task cluttered-place-red-in-green \
      --checkpoint .gpusnap30/prg-two-stream --episodes 100 --n-additional $k --set task.clutter.layout=pile \
      --batch-size 100 --policy pp-random-push --out $R/eval/pprandom-pile-$k.json > $R/eval-tab5-$k.log 2>&1
    log "end tab5 $k rc=$?" ) &
done
hrl cbi-romannet romannet &
log "start demos"
XLA_PYTHON_CLIENT_MEM_FRACTION=0.1 python3 -m experiments.collect_demos --task block-insertion \
  --episodes 10 --out $R/demos/block-insertion-10 > $R/demos.log 2>&1
log "end demos rc=$?"
( bc bi-romannet-bc3000 romannet-bc 3000
  hrl cbi-romannet-demo romannet-demo --option-checkpoint $R/work/bi-romannet-bc3000 \
    --set compare_pick_place_only=false ) &
( bc bi-two-stream two-stream 1000
  evaluate cbi-pponly $R/work/bi-two-stream &
  evaluate cbi-pprandom $R/work/bi-two-stream --policy pp-random-push &
  hrl cbi-hclm hclm --option-checkpoint $R/work/bi-two-stream --set compare_pick_place_only=false
  wait ) &
wait
log "DONE"
touch $R/DONE
