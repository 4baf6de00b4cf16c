#!/bin/bash
# The GPU job for the next lease (issue 13 item 5; session 29's job.sh with chainA.sh's 3000-update
# option folded in): the cpu-preset baselines on cluttered-block-insertion,
# session 23's protocol (epoch 1 under a 1-minute budget, then --resume for epoch 2, the best
# epoch tested on the 100 test seeds, 100 worlds at once). No CLIP. Chains side by side:
#  B: RoManNet (all RL);
#  A: RoManNet-bc option on block-insertion (10 oracle demos, 3000 updates: 4 % in session 29), then RoManNet-demo;
#  C: two-stream option on block-insertion (same demos, 1000 updates), Pick&Place-only and
#     Pick&Place+Random push with it, then HCLM.
R=/tmp/g30; mkdir -p $R/work $R/eval
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
T=cluttered-block-insertion
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python3 -c \
  'import jax, mujoco, flax; print("jax", jax.__version__, "mujoco", mujoco.__version__, "flax", flax.__version__, jax.devices())'; nproc; cat $(dirname $0)/commit.txt; } > $R/machine.txt 2>&1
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
    XLA_PYTHON_CLIENT_MEM_FRACTION=0.2 python3 -m experiments.train --task $T --method $method \
      --preset cpu "$@" --time-budget 1 --test-episodes 1 $extra \
      --run-dir $R/work/$name --no-progress >> $R/$name.train.log 2>&1
    log "end $name train $extra rc=$?"
  done
  keep $name
  evaluate $name $R/work/$name
}
bc() {  # NAME METHOD STEPS: BC on clean block-insertion, 10 demos, 100-episode test
  log "start $1 bc"
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.2 python3 -m experiments.train --task block-insertion --method $2 \
    --preset cpu --data-dir $R/demos --rollout-batch-size 100 --steps $3 \
    --set compare_untrained=false --run-dir $R/work/$1 --no-progress > $R/$1.train.log 2>&1
  log "end $1 bc rc=$?"; keep $1
}
hrl cbi-romannet romannet &
log "start demos"
XLA_PYTHON_CLIENT_MEM_FRACTION=0.1 python3 -m experiments.collect_demos --task block-insertion \
  --episodes 10 --out $R/demos/block-insertion-10 > $R/demos.log 2>&1
log "end demos rc=$?"
( bc bi-romannet-bc romannet-bc 3000
  hrl cbi-romannet-demo romannet-demo --option-checkpoint $R/work/bi-romannet-bc \
    --set compare_pick_place_only=false ) &
( bc bi-two-stream two-stream 1000
  evaluate cbi-pponly $R/work/bi-two-stream &
  evaluate cbi-pprandom $R/work/bi-two-stream --policy pp-random-push &
  hrl cbi-hclm hclm --option-checkpoint $R/work/bi-two-stream --set compare_pick_place_only=false
  wait ) &
wait
log "DONE"
touch $R/DONE
# Poll with calls that follow each other at once (session 29: the machine was handed back
# about 30 s after a call ended, and everything not yet under $OUT was lost).
