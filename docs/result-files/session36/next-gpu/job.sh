#!/bin/bash
# The next GPU lease's job (issue 12's two-stream BC bound), written in session 36 after its H200
# run: default-preset two-stream BC ran 7.9-9.9 updates/s (9.03 over 20 chunks) with the SM clock
# at 1980 MHz and the GPU busy only 43-51 % of the time while it trained, and compiles took
# 272 s (the update) + about 170 s (the first validation) on a fresh machine.
# Copy this and poll.sh into an ignored .gpusnapNN/ that every call carries with .whl31/; start
# detached from the repository root with the wheels on PYTHONPATH (see session 35's note).
# (0)  the update timed in a fresh process with a Perfetto trace of 2 updates: gaps between
#      kernels (the host or a sync) or back-to-back kernels (the GPU's own speed). XLA's
#      per-fusion autotune cache is written to $ATC.
# (0b) the same in a new process with the JAX compilation cache off and $ATC warm: how much of
#      the 272 s compile is autotuning that a shared autotune cache saves for every later
#      program of the lease (BC's update, its policy, HCLM's).
# (0f) the same with one flat Adam per network (next-gpu/bc_rate_flat.py: the same math with
#      a third of the argument buffers and a quarter fewer fusions): faster if the host is
#      what limits the update.
# (0c) the same with autotuning off (--xla_gpu_autotune_level=0): its compile and its rate.
# (1)  the full two-stream BC protocol on block-stacking with $ATC, for what the lease has left.
# Unknown XLA flags abort a process at start: each step's rc and log say so, the next step runs.
R=/tmp/gn; W=/tmp/wn; ATC=/tmp/autotune; mkdir -p $R $W $ATC
export PYTHONUNBUFFERED=1 HCLM_JAX_CACHE=/tmp/jaxcache
T0=$(date +%s)
log() { echo "[$(date -u +%T)] $*" | tee -a $R/job.log; }
nvidia-smi > $R/machine.txt 2>&1
# the host CPU: a host-bound update runs at the speed of the thread that launches its kernels
lscpu 2>/dev/null | grep -E "Model name|^CPU\(s\)|MHz" >> $R/machine.txt
python3 -c 'import jax, jaxlib; print("jax", jax.__version__, "jaxlib", jaxlib.__version__)' >> $R/machine.txt 2>&1
nohup nvidia-smi --query-gpu=timestamp,clocks.sm,temperature.gpu,power.draw,utilization.gpu,memory.used \
  --format=csv -l 5 > $R/gpu_clocks.csv 2>&1 &
RATE=docs/result-files/session34/gpu/bc_rate.py
AT="--xla_gpu_per_fusion_autotune_cache_dir=$ATC"
log "start (0) bc_rate, autotune cache $ATC"
XLA_FLAGS="$AT" BC_RATE_PROFILE=$R/profile0 timeout -k 10 420 python3 $RATE \
  $R/bc_rate0.jsonl two-stream:3:40 > $R/bc_rate0.log 2>&1
log "end (0) rc=$?"
python3 docs/result-files/session36/cpu/trace_summary.py "$(find $R/profile0 -name perfetto_trace.json.gz | head -n 1)" 2 \
  > $R/trace0.json 2>&1
log "start (0b) bc_rate, jax cache off, autotune cache warm"
XLA_FLAGS="$AT" HCLM_JAX_CACHE=off timeout -k 10 360 python3 $RATE \
  $R/bc_rate0b.jsonl two-stream:3:40 > $R/bc_rate0b.log 2>&1
log "end (0b) rc=$?"
log "start (0f) bc_rate_flat (one flat Adam per network), autotune cache warm"
XLA_FLAGS="$AT" timeout -k 10 360 python3 docs/result-files/session36/next-gpu/bc_rate_flat.py \
  $R/bc_rate0f.jsonl two-stream:3:40 > $R/bc_rate0f.log 2>&1
log "end (0f) rc=$?"
log "start (0c) bc_rate, jax cache off, autotune level 0"
XLA_FLAGS="--xla_gpu_autotune_level=0" HCLM_JAX_CACHE=off timeout -k 10 360 python3 $RATE \
  $R/bc_rate0c.jsonl two-stream:3:40 > $R/bc_rate0c.log 2>&1
log "end (0c) rc=$?"
find $R -name '*.xplane.pb' -delete 2>/dev/null  # keep the small Perfetto traces only
# --time-budget counts from the start of training, after the demos (about 210 s on a fresh
# machine): the process limit adds them.
left=$(( (1500 - ($(date +%s) - T0)) / 60 - 4 )); left=$(( left < 4 ? 4 : left ))
log "start (1) bc two-stream block-stacking, train budget ${left} min"
(cd $W && XLA_FLAGS="$AT" timeout -k 10 $(( left * 60 + 300 )) python3 -m experiments.train \
  --task block-stacking --method two-stream --preset default --run-dir bs-two-stream \
  --time-budget $left --no-progress) > $R/bc.log 2>&1
log "end (1) rc=$?"
for f in results.json metrics.jsonl learning_curve.png; do cp $W/bs-two-stream/$f $R/bc.$f; done
touch $R/DONE
