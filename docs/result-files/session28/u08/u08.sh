#!/bin/bash
# Issue 12's learning check of a lower update rate: session 27's Table IV HCLM row (abl.sh hclm:
# cpu preset, BC two-stream option, 2 of 6 epochs, 100 test seeds; 60 %, 6.14) with 0.8 updates
# per world-step instead of the preset's 2 (the cut that 1 -> 0.4 is at the default preset).
. /work/env.sh; cd /work/runs28/snap
for part in 1 2; do
  if [ $part = 1 ]; then extra="--test-episodes 1"; else extra="--resume"; fi
  python -m experiments.train --task cluttered-place-red-in-green --preset cpu --option-checkpoint /work/runs24/prg-two-stream \
    --set compare_pick_place_only=false --set train.hrl.updates_per_step=0.8 --time-budget 1 $extra \
    --run-dir /work/runs28/cprg-hclm-u08 --no-progress
  echo "=== part $part done rc=$? $(date -u +%T)"
done
