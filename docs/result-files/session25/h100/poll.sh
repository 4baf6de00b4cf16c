#!/bin/bash
# Copies the GPU job's small files to $OUT and prints where it stands.
R=/tmp/g25
cat $R/job.log 2>/dev/null
for f in bench_bc.log bc_default.log bench_ts.log; do [ -f $R/$f ] && { echo "--- $f"; tail -n 8 $R/$f; }; done
nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader 2>/dev/null
tar czf $OUT/g25.tgz --exclude='work' -C /tmp g25 2>/dev/null
ls -la $OUT
