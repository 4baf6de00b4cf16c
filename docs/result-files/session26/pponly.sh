#!/bin/bash
# Pick&Place-only (the BC two-stream option alone) on the pile at one cube count.
. /work/env.sh
k=$1
echo "=== pponly $k $(date -u +%T)"
python -m experiments.evaluate --task cluttered-place-red-in-green --checkpoint /work/runs24/prg-two-stream \
  --episodes 100 --n-additional $k --set task.clutter.layout=pile --batch-size 10 \
  --out /work/runs26/tab5/pponly-pile-$k.json
echo "=== done pponly $k $(date -u +%T)"
