#!/bin/bash
# Poll of session 37's next-gpu/job.sh (copy both into an ignored .gpusnap37/ that every call
# carries). Drops the autotuner warnings that fill the logs; packs /tmp/gn into $OUT/gn.tgz.
R=/tmp/gn
cat $R/job.log 2>/dev/null
for f in $R/*.log; do [ -f $f ] && { echo "--- $f"; grep -v -E "cuda_timer|Delay kernel" $f | tail -n 4 | cut -c 1-400; }; done
nvidia-smi --query-gpu=utilization.gpu,memory.used,clocks.sm --format=csv,noheader 2>/dev/null
cp /tmp/wn/bs-two-stream/metrics.jsonl $R/bc.metrics.partial.jsonl 2>/dev/null
tar czf $OUT/gn.tgz -C /tmp gn 2>/dev/null
ls -la $OUT
