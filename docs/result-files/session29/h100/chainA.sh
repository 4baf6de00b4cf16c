#!/bin/bash
# Chain A again (session 29): the 1000-update RoManNet-bc option solved 0 of 100 block-insertion
# test episodes (place loss still 7.7), so 3000 updates, then RoManNet-demo with it.
R=/tmp/g29; mkdir -p $R/work $R/eval
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
T=cluttered-block-insertion
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
keep() { cp $R/work/$1/results.json $R/eval/$1.results.json 2>/dev/null; cp $R/work/$1/metrics.jsonl $R/eval/$1.metrics.jsonl 2>/dev/null; }
log "start chainA.sh"
log "start bi-romannet-bc3000 bc"
XLA_PYTHON_CLIENT_MEM_FRACTION=0.2 python3 -m experiments.train --task block-insertion --method romannet-bc \
  --preset cpu --data-dir $R/demos --rollout-batch-size 100 --steps 3000 \
  --set compare_untrained=false --run-dir $R/work/bi-romannet-bc3000 --no-progress > $R/bi-romannet-bc3000.train.log 2>&1
log "end bi-romannet-bc3000 bc rc=$?"; keep bi-romannet-bc3000
name=cbi-romannet-demo3000
for extra in "" "--resume"; do
  log "start $name train $extra"
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.2 python3 -m experiments.train --task $T --method romannet-demo \
    --preset cpu --option-checkpoint $R/work/bi-romannet-bc3000 --set compare_pick_place_only=false \
    --time-budget 1 --test-episodes 1 $extra --run-dir $R/work/$name --no-progress >> $R/$name.train.log 2>&1
  log "end $name train $extra rc=$?"
done
keep $name
log "start eval $name"
XLA_PYTHON_CLIENT_MEM_FRACTION=0.1 python3 -m experiments.evaluate --task $T --checkpoint $R/work/$name \
  --episodes 100 --batch-size 100 --out $R/eval/$name.json > $R/eval-$name.log 2>&1
log "end eval $name rc=$?"
touch $R/DONE_A
