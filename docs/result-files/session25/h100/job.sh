#!/bin/bash
# Session 25's GPU job (issue 12): BC update with the transport correlation by conv and by FFT
# at the default preset, then a full default-preset two-stream BC run with the FFT correlation.
# Started detached (setsid) from the repo root; everything small lands in /tmp/g25.
R=/tmp/g25; mkdir -p $R/work
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
REPO=$(pwd)
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python3 -c \
  'import jax, mujoco, flax; print("jax", jax.__version__, "mujoco", mujoco.__version__, "flax", flax.__version__, jax.devices())'; nproc; } > $R/machine.txt 2>&1
log "machine: $(tr '\n' ' ' < $R/machine.txt)"
log "start bench_bc"
timeout -k 10 480 python3 -m experiments.bench --what train --presets default \
  --algorithms bc-transporter --correlations conv,fft --iters 8 \
  --out $R/bench_bc.jsonl --profile $R/profile > $R/bench_bc.log 2>&1
log "end bench_bc rc=$?"
find $R/profile -name '*.xplane.pb' -delete 2>/dev/null
log "start bc_default"
(cd $R/work && timeout -k 10 1080 python3 -m experiments.train --task place-red-in-green \
  --method two-stream --preset default --set network.correlation=fft --set compare_untrained=false \
  --run-dir prg-two-stream-default-fft --time-budget 9 --no-progress) > $R/bc_default.log 2>&1
log "end bc_default rc=$?"
mkdir -p $R/runs; for f in results.json metrics.jsonl learning_curve.png; do
  cp $R/work/prg-two-stream-default-fft/$f $R/runs/ 2>/dev/null; done
log "start bench_ts"
timeout -k 10 300 python3 -m experiments.bench --what train --presets default \
  --algorithms bc-two-stream --correlations fft,conv --iters 8 \
  --out $R/bench_ts.jsonl > $R/bench_ts.log 2>&1
log "end bench_ts rc=$?"
log "DONE"
touch $R/DONE
