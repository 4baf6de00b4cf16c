#!/bin/bash
# HCLM trained on the pile (6 cubes) at each cube count.
. /work/env.sh
for k in "$@"; do
  echo "=== hclm $k $(date -u +%T)"
  python -m experiments.evaluate --task cluttered-place-red-in-green --checkpoint /work/runs25/cprg-hclm-pile \
    --episodes 100 --n-additional $k --batch-size 10 \
    --out /work/runs26/tab5/hclm-pile-$k.json
  echo "=== done hclm $k $(date -u +%T)"
done
