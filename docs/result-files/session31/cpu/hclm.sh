#!/bin/bash
# Session 27's Table IV HCLM protocol (cpu preset, 2 of 6 epochs: epoch 1 under a 1-minute
# budget, then --resume), with session 31's option (demos and the env with kinematic moves).
. /work/env.sh
while ! grep -q "^rc=" /work/runs31/prg/train.log; do sleep 5; done
for part in 1 2; do
  if [ $part = 1 ]; then extra="--test-episodes 1"; else extra="--resume"; fi
  python -m experiments.train --task cluttered-place-red-in-green --preset cpu --option-checkpoint /work/runs31/prg/prg-two-stream \
    --time-budget 1 $extra --run-dir /work/runs31/cprg-hclm --no-progress
  echo "=== part $part done rc=$? $(date -u +%T)"
done
