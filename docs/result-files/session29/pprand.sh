#!/bin/bash
# Pick&Place+Random push on the pile at the counts given (session 27's command at 6 cubes).
. /work/env.sh; cd /work/snap29
for k in "$@"; do  # one count per process run
python -m experiments.evaluate --task cluttered-place-red-in-green --checkpoint /work/runs24/prg-two-stream --episodes 100 --n-additional $k --set task.clutter.layout=pile --batch-size 10 --policy pp-random-push --out /work/runs29/tab5/pprandom-pile-$k.json
echo "=== $k done rc=$? $(date -u +%T)"
done
