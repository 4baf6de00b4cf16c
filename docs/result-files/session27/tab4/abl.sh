#!/bin/bash
# Table IV at the cpu preset, the 2-epoch protocol of session 20's HCLM row (6 epochs planned,
# stopped after 2): budget 1 min stops after epoch 1 (1-episode test), --resume runs epoch 2 and
# tests the best epoch on the 100 test seeds. Usage: abl.sh NAME OPTION [extra args...]
. /work/env.sh
name=$1; option=$2; shift 2
for part in 1 2; do
  if [ $part = 1 ]; then extra="--test-episodes 1"; else extra="--resume"; fi
  python -m experiments.train --task cluttered-place-red-in-green --preset cpu --option-checkpoint $option \
    --set compare_pick_place_only=false --time-budget 1 $extra "$@" \
    --run-dir /work/runs27/cprg-$name --no-progress
  echo "=== $name part $part done rc=$? $(date -u +%T)"
done
