#!/bin/bash
# Copies the GPU job's small files to $OUT and prints where it stands.
R=/tmp/g32
cat $R/job.log 2>/dev/null
for f in $R/*.log; do [ -f $f ] && { echo "--- $f"; tail -n 3 $f; }; done
nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader 2>/dev/null
cp /tmp/w32/cbi-hclm/metrics.jsonl $R/cbi-hclm.metrics.partial.jsonl 2>/dev/null
tar czf $OUT/g32.tgz -C /tmp g32 2>/dev/null
ls -la $OUT
