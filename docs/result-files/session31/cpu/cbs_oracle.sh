#!/bin/bash
# cluttered-block-stacking's oracle on the first 20 test seeds, kinematic then servoed moves (this CPU).
. /work/env.sh
for mode in true false; do
  nice -n 19 python -m experiments.bench --what oracle --tasks cluttered-block-stacking --episodes 20 --batch-size 10 \
    --set env.primitive.kinematic_moves=$mode --out /work/runs31/orc/cbs_$mode.jsonl > /work/runs31/orc/cbs_$mode.log 2>&1
  echo "$mode rc=$? $(date -u +%T)" >> /work/runs31/orc/done.txt
done
