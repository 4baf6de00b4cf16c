#!/bin/bash
. /work/env.sh
python -m experiments.train --task place-red-in-green --method two-stream --preset cpu --steps 500 --rollout-batch-size 10 --set compare_untrained=false --run-dir /work/runs24/prg-two-stream --no-progress
echo "=== option done $(date -u +%T)"
