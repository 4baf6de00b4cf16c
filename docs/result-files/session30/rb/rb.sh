#!/bin/bash
# Issue 12's replay-batch lever at CPU scale: session 27's Table IV HCLM row (cpu preset, BC
# two-stream option, 2 of 6 epochs, 100 test seeds; batch 4 x 2 updates per world-step: 60 %,
# 6.14) at a larger replay batch with the same 8 samples per world-step. Args: NAME BATCH UPS.
. /work/env.sh; cd /work/ci30
name=$1 b=$2 u=$3
for part in 1 2; do
  if [ $part = 1 ]; then extra="--test-episodes 1"; else extra="--resume"; fi
  python -m experiments.train --task cluttered-place-red-in-green --preset cpu --option-checkpoint /work/runs24/prg-two-stream \
    --set compare_pick_place_only=false --set train.hrl.replay.batch_size=$b --set train.hrl.replay.min_size=$(( b > 8 ? b : 8 )) \
    --set train.hrl.updates_per_step=$u --time-budget 1 $extra --run-dir /work/runs30/rb/cprg-hclm-$name --no-progress
  echo "=== part $part done rc=$? $(date -u +%T)"
done
