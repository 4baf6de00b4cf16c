#!/bin/bash
# Session 37's GPU job (issue 12: default-preset two-stream BC within 10 minutes per task).
# Session 36's H200 ran the update at 9.03/s with the GPU busy about half the time; this job
# tries the one lever that changes no result, Adam over one flat vector per network
# (BCConfig.flat_optimizer), and session 25's unexplained 17/s (its run's memory was not
# preallocated, session 36's was), then runs the full protocol with whichever was fastest.
# Copy this and poll.sh into an ignored .gpusnap37/ that every call carries with .whl31/;
# start it detached from the repository root with the wheels on PYTHONPATH.
# (A)  rate37.py in one process, memory preallocated (75 %): per-leaf, then flat; 3 blocks of
#      40 updates each, then a Perfetto trace of 2 updates of each (summarised by
#      session 36's trace_summary.py). 100 oracle demos of block-stacking are collected
#      at the same time in another process (15 % of the memory); they end during (A)'s first
#      compile (the rows' unix_time and demos.log's end say whether they overlapped).
# (B)  the same two programs from the compilation cache, memory not preallocated.
# (C)  the full protocol (experiments.train, default preset, the demos of (A)) with the
#      fastest of the four (variant, allocator), for the time left before the deadline.
R=/tmp/gn; W=/tmp/wn; ATC=/tmp/autotune; mkdir -p $R $W $ATC
export PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
# JOB_PRESET, JOB_DEMOS, RATE_PRESET, RATE_BLOCKS, RATE_PER (default, 100, default, 3, 40)
# exist for a CPU dry run only
P=${JOB_PRESET:-default}; ND=${JOB_DEMOS:-100}
T0=$(date +%s); DEADLINE=$(( T0 + ${JOB_SECONDS:-1500} ))
N=docs/result-files/session37/next-gpu; TS=docs/result-files/session36/cpu/trace_summary.py
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
nvidia-smi > $R/machine.txt 2>&1
lscpu 2>/dev/null | grep -E "Model name|^CPU\(s\)|MHz" >> $R/machine.txt
python3 -c 'import jax, jaxlib; print("jax", jax.__version__, "jaxlib", jaxlib.__version__)' >> $R/machine.txt 2>&1
nohup nvidia-smi --query-gpu=timestamp,clocks.sm,temperature.gpu,power.draw,utilization.gpu,memory.used \
  --format=csv -l 5 > $R/gpu_clocks.csv 2>&1 &
# XLA's per-fusion autotune cache, shared by the processes; an unknown flag aborts a process
AT="--xla_gpu_per_fusion_autotune_cache_dir=$ATC"
XLA_FLAGS="$AT" python3 -c 'import jax; jax.numpy.zeros(1).block_until_ready()' > $R/flagcheck.log 2>&1 \
  || { log "autotune cache flag refused: without it"; AT=""; }
log "start demos (background) and (A)"
(cd $W && XLA_FLAGS="$AT" XLA_PYTHON_CLIENT_MEM_FRACTION=.15 timeout -k 10 600 python3 -m experiments.collect_demos \
  --task block-stacking --episodes $ND --batch-size $ND --out $W/data/block-stacking-$ND; \
  echo "demos rc=$? end $(date +%s)") > $R/demos.log 2>&1 &
DEMOS=$!
XLA_FLAGS="$AT" XLA_PYTHON_CLIENT_MEM_FRACTION=.75 timeout -k 10 720 python3 $N/rate37.py \
  $R/rate_a.jsonl per-leaf,flat ${RATE_BLOCKS:-3} ${RATE_PER:-40} --profile $R/prof > $R/rate_a.log 2>&1
log "end (A) rc=$?"
find $R/prof -name '*.xplane.pb' -delete 2>/dev/null
for v in per-leaf flat; do
  t=$(find $R/prof/$v -name perfetto_trace.json.gz 2>/dev/null | head -n 1)
  [ -n "$t" ] && python3 $TS "$t" 2 > $R/trace_$v.json 2>&1
done
log "start (B) not preallocated"
XLA_FLAGS="$AT" XLA_PYTHON_CLIENT_PREALLOCATE=false timeout -k 10 300 python3 $N/rate37.py \
  $R/rate_b.jsonl per-leaf,flat ${RATE_BLOCKS:-3} ${RATE_PER:-40} > $R/rate_b.log 2>&1
log "end (B) rc=$?"
wait $DEMOS; log "demos: $(tail -n 1 $R/demos.log)"
# the fastest (variant, allocator): median of each one's blocks 1 and 2
read V PRE <<< $(python3 - $R/rate_a.jsonl $R/rate_b.jsonl <<'PY'
import json, statistics, sys
rates = {}
for path in sys.argv[1:]:
    try:
        for line in open(path):
            r = json.loads(line)
            if r["block"] >= 1:
                rates.setdefault((r["variant"], r["preallocate"]), []).append(r["updates_per_s"])
    except FileNotFoundError:
        pass
best = max(rates, key=lambda k: statistics.median(rates[k])) if rates else ("per-leaf", "default")
print(best[0], best[1])
PY
)
FLAT=$([ "$V" = flat ] && echo true || echo false)
PREENV=$([ "$PRE" = false ] && echo "XLA_PYTHON_CLIENT_PREALLOCATE=false" || echo "XLA_PYTHON_CLIENT_PREALLOCATE=true")
left=$(( DEADLINE - $(date +%s) - 120 )); min=$(( left / 60 )); min=$(( min < 3 ? 3 : min ))
log "start (C) bc two-stream block-stacking, flat_optimizer=$FLAT, $PREENV, train budget ${min} min"
(cd $W && env $PREENV XLA_FLAGS="$AT" timeout -k 10 $(( min * 60 + 240 )) python3 -m experiments.train \
  --task block-stacking --method two-stream --preset $P --data-dir $W/data \
  --set bc.flat_optimizer=$FLAT --run-dir bs-two-stream --time-budget $min --no-progress) > $R/bc.log 2>&1
log "end (C) rc=$?"
for f in results.json metrics.jsonl learning_curve.png config.json; do cp $W/bs-two-stream/$f $R/bc.$f 2>/dev/null; done
touch $R/DONE
