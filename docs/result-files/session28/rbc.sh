#!/bin/bash
# Session 21's RoManNet-bc option again (GR-ConvNet pick/place by BC on the 10 demos), stopped at step 1000
# (session 21's best step), then RoManNet-demo on the pile, session 23's HCLM pile protocol (epoch 1, resume, epoch 2).
. /work/env.sh
python -m experiments.train --task place-red-in-green --method romannet-bc --preset cpu \
  --data-dir data/demos --rollout-batch-size 10 --steps 1000 --set compare_untrained=false \
  --run-dir /work/runs28/prg-romannet-bc --no-progress
echo "=== option done rc=$? $(date -u +%T)"
for extra in "" "--resume"; do
python -m experiments.train --task cluttered-place-red-in-green --method romannet-demo --preset cpu \
  --option-checkpoint /work/runs28/prg-romannet-bc --set task.clutter.layout=pile \
  --set compare_pick_place_only=false --time-budget 1 --test-episodes 1 $extra \
  --run-dir /work/runs28/cprg-romannet-demo-pile --no-progress
echo "=== rdemo part done rc=$? $(date -u +%T)"
done
