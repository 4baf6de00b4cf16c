#!/bin/bash
. /work/env.sh
python -m experiments.train --task place-red-in-green --method transporter --preset cpu --steps 500 --rollout-batch-size 10 --set compare_untrained=false --run-dir /work/runs27/prg-transporter --no-progress
echo "=== option done rc=$? $(date -u +%T)"
bash /work/runs27/abl.sh hclm-original-transporter /work/runs27/prg-transporter
bash /work/runs27/abl.sh hclm-no-hierarchy /work/runs24/prg-two-stream --ablation no-hierarchy
