#!/bin/bash
# Copies the GPU job's small files to $OUT and prints where it stands.
R=/tmp/g26
cat $R/job.log 2>/dev/null
for f in bench_hclm.log hclm_run.log; do [ -f $R/$f ] && { echo "--- $f"; tail -n 8 $R/$f; }; done
nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader 2>/dev/null
tar czf $OUT/g26.tgz --exclude='work' -C /tmp g26 2>/dev/null
ls -la $OUT
