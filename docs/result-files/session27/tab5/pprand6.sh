#!/bin/bash
. /work/env.sh
python -m experiments.evaluate --task cluttered-place-red-in-green --checkpoint /work/runs24/prg-two-stream --episodes 100 --n-additional 6 --set task.clutter.layout=pile --batch-size 10 --policy pp-random-push --out /work/runs27/tab5/pprandom-pile-6.json
echo "=== done rc=$? $(date -u +%T)"
