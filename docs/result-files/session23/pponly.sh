#!/bin/bash
# Pick&Place-only (the BC two-stream option alone) on the pile at each cube count.
. /work/env.sh
for k in "$@"; do
  echo "=== pponly $k $(date -u +%T)"
  python -m experiments.evaluate --task cluttered-place-red-in-green --checkpoint /work/runs23/prg-two-stream \
    --episodes 100 --n-additional $k --set task.clutter.layout=pile --batch-size 10 \
    --out /work/runs23/tab5/pponly-pile-$k.json
  echo "=== done pponly $k $(date -u +%T)"
done
