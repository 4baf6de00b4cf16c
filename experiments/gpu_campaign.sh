#!/usr/bin/env bash
# One GPU session's measurements for docs/results.md, in a fixed wall-clock budget:
#   A. simulator benchmark alone on the GPU  (python -m experiments.bench --what env)
#   B. per task (block-insertion, place-red-in-green): 100 oracle demos, then BC of the
#      Transporter and of the two-stream Transporter side by side, then HCLM on the cluttered
#      task with that two-stream option (python -m experiments.train ...), and beside it the
#      Pick&Place-only and Pick&Place+Random push baselines (experiments.evaluate)
#   C. oracle benchmark of all twelve tasks, 100 test episodes each (--what oracle)
# B and C share the GPU after A. Training phases get --time-budget so that every run still
# validates, tests and writes results.json before DEADLINE_S.
#
#   bash experiments/gpu_campaign.sh OUT_DIR [DEADLINE_S]
#
# Run from the repository root (PYTHONPATH must reach hclm_jax). OUT_DIR gets campaign.log,
# one log per job, bench/oracle JSONL, runs/*/{results.json,metrics.jsonl}, and at the end
# DONE and results.tgz (everything but checkpoints and demo data).
set -u
R=$(realpath -m "${1:?usage: gpu_campaign.sh OUT_DIR [DEADLINE_S]}")
DEADLINE_S=${2:-1320}
REPO=$(pwd)
mkdir -p "$R"
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1
export HCLM_JAX_CACHE=${HCLM_JAX_CACHE:-/tmp/jaxcache}
export PYTHONPATH=${PYTHONPATH:-$REPO}
T0=$(date +%s)
now() { echo $(( $(date +%s) - T0 )); }
log() { echo "[$(now) s] $*" | tee -a "$R/campaign.log"; }
left() { echo $(( DEADLINE_S - $(now) )); }
# job NAME TIMEOUT_S CMD...: runs CMD in $R (so runs/ and data/ land there), logs to $R/NAME.log.
job() {
  local name=$1 t=$2; shift 2
  if [ "$t" -le 30 ]; then log "skip $name: no time left"; return 1; fi
  log "start $name (limit $t s): $*"
  (cd "$R" && timeout -k 10 "$t" "$@") > "$R/$name.log" 2>&1
  local rc=$?
  log "end $name rc=$rc"
  return $rc
}

{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python3 -c \
  'import jax, mujoco, flax; print("jax", jax.__version__, "mujoco", mujoco.__version__, "flax", flax.__version__, jax.devices())'; \
  nproc; } > "$R/machine.txt" 2>&1
log "machine: $(tr '\n' ' ' < "$R/machine.txt")"

# A. simulator benchmark, alone on the GPU (three batch sizes when the deadline is short).
bench_batches=1,16,256,1024,4096 bench_iters=3 bench_t=330
if [ "$DEADLINE_S" -lt 1500 ]; then bench_batches=1,256,4096 bench_iters=2 bench_t=200; fi
job bench_env $(( $(left) < bench_t ? $(left) : bench_t )) python3 -m experiments.bench \
  --what env --batch-sizes $bench_batches --iters $bench_iters --out "$R/bench_env.jsonl"

# B. demos -> BC (both methods) -> HCLM, one chain per task.
chain() {
  local task=$1
  job "demos_$task" $(( $(left) - 300 )) python3 -m experiments.collect_demos --task "$task" \
    --episodes 100 --batch-size 50 --out "data/demos/$task-100" || return
  # With time for HCLM (>= 900 s left): ~1/3 of it for BC, the rest HCLM; else BC only.
  local with_hclm=1 bc_budget_s=$(( ($(left) - 120) / 3 ))
  [ $bc_budget_s -gt 420 ] && bc_budget_s=420
  if [ "$(left)" -lt 900 ]; then with_hclm=0; bc_budget_s=$(( $(left) - 300 )); fi
  local bc_min; bc_min=$(python3 -c "print(max($bc_budget_s - 90, 30) / 60)")  # 90 s: test
  local bc_limit=$(( bc_budget_s + 240 < $(left) - 20 ? bc_budget_s + 240 : $(left) - 20 ))
  for m in transporter two-stream; do
    job "bc_${task}_$m" $bc_limit python3 -m experiments.train --task "$task" \
      --method "$m" --time-budget "$bc_min" --no-progress &
  done
  wait  # both BC runs (HCLM needs the two-stream one)
  # Pick&Place-only baseline (paper Table II): the clean task's BC option on the cluttered task.
  job "pponly_cluttered-$task" $(( $(left) - 15 )) python3 -m experiments.evaluate \
    --task "cluttered-$task" --checkpoint "runs/$task-two-stream" --episodes 100 \
    --out "pponly_cluttered-$task.json" &
  job "pprandompush_cluttered-$task" $(( $(left) - 15 )) python3 -m experiments.evaluate \
    --task "cluttered-$task" --checkpoint "runs/$task-two-stream" --episodes 100 \
    --policy pp-random-push --out "pprandompush_cluttered-$task.json" &
  if [ $with_hclm = 0 ]; then log "skip hclm_cluttered-$task: too little time left"; wait; return; fi
  local h_min; h_min=$(python3 -c "print(max($(left) - 330, 60) / 60)")  # 330 s: val + test
  job "hclm_cluttered-$task" $(( $(left) - 15 )) python3 -m experiments.train \
    --task "cluttered-$task" --time-budget "$h_min" --eval-episodes 32 --no-progress
  wait
}
if [ "$(left)" -gt 450 ]; then
  chain block-insertion &
  chain place-red-in-green &
else
  log "skip demos, BC and HCLM: $(left) s left"
fi

# C. oracle benchmark, four processes of three tasks.
for group in block-insertion,cluttered-block-insertion,stack-block-pyramid \
             place-red-in-green,cluttered-place-red-in-green,cluttered-stack-block-pyramid \
             align-box-corner,cluttered-align-box-corner,block-stacking,cluttered-block-stacking \
             packing-boxes,cluttered-packing-boxes; do
  job "oracle_${group%%,*}" $(( $(left) - 60 )) python3 -m experiments.bench --what oracle \
    --tasks "$group" --episodes 100 --batch-size 100 --out "$R/oracle.jsonl" &
done
wait
log "all jobs ended"
(cd "$R" && tar czf results.tgz --exclude='checkpoints' --exclude='data' --exclude='results.tgz' \
  --exclude='*.tmp' .)
touch "$R/DONE"
log "wrote $R/results.tgz"
