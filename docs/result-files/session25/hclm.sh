#!/bin/bash
# Session 23's HCLM pile run again: preset epochs (6), stopped by the budget after epoch 1, then
# resumed for epoch 2 (session 23 did the same; the PER beta schedule follows the planned epochs).
. /work/env.sh
for extra in "" "--resume"; do
python -m experiments.train --task cluttered-place-red-in-green --preset cpu --option-checkpoint /work/runs24/prg-two-stream \
  --set task.clutter.layout=pile --set compare_pick_place_only=false --time-budget 1 --test-episodes 1 $extra \
  --run-dir /work/runs25/cprg-hclm-pile --no-progress
echo "=== hclm part done $(date -u +%T)"
done
