#!/usr/bin/env bash
# One GPU lease's measurements, sized to the lease (issue 12 item 6): ONE process on the GPU at
# a time, every job under a wall-clock limit drawn from DEADLINE_S, results as small JSON / PNG
# files (no checkpoints, no demo data) under OUT_DIR.
#
#   bash experiments/gpu_campaign.sh OUT_DIR [DEADLINE_S] [PRESET] [DRY]
#
#   DEADLINE_S  whole campaign, compilation included (default 1500 s = 25 min of a 30-min lease)
#   PRESET      preset of the training runs: cpu (default: the CPU-scale runs, minutes on a
#               GPU) or default (the paper's sizes: with the FFT transport correlation and the
#               default preset's flat Adam one H100 ran two-stream BC at 19 updates/s, and its
#               whole protocol in 9.1 minutes with compiles, session 37; HCLM's full
#               protocol alone took 16.4 min on one H200 on cluttered-block-insertion
#               with the oracle option, session 32, and 16.9 min on one H100
#               on cluttered-block-stacking at the default preset's 0.11 updates
#               per world-step on the long-horizon tasks, session 33, so BC and HCLM together
#               do not fit a lease)
#   $CAMPAIGN_BENCH_PRESETS: the presets of bench_train (default: PRESET), e.g. default,cpu
#   DRY         1: a dry run with the small preset and the smallest settings of every job
#               (tests/test_gpu_campaign.py runs it on CPU, so that the script cannot break
#               unnoticed); 0 (default): the real campaign
#
# Jobs, in order, each skipped when too little time is left:
#   1. bench_train: XLA cost / memory of the BC and HCLM updates and updates/s (--what train)
#   2. bench_env: primitives/s and heightmaps/s at three batch sizes (--what env)
#   3. bc: demos + two-stream BC on TASK (the HCLM option), 100 test episodes
#   4. hclm: HCLM on cluttered-TASK with that option, and Pick&Place-only on the
#      same seeds (results.json), validation and a 100-episode test inside the time budget
#   5. pp_random_push: Pick&Place+Random push with the same option and seeds
#   6. bc_transporter: Transporter BC on TASK
# TASK is $CAMPAIGN_TASK (default block-insertion; place-red-in-green is where HCLM learns best at
# the cpu preset).
# $CAMPAIGN_JOBS (comma-separated, default all of them) runs only the jobs named, e.g.
# bench_train,bc,hclm,pp_random_push: bench_env was measured on two leases already, and at the
# cpu preset HCLM's one world steps at about 2.4 primitives/s on an H200 (batch 1), so its run
# needs most of a lease.
# Each training run gets --time-budget so that it still validates, tests and writes
# results.json before its limit. Run from the repository root. OUT_DIR gets campaign.log (one
# line per job start / end with elapsed seconds), one log per job, bench JSONL, and
# runs/NAME/{results.json,metrics.jsonl,learning_curve.png}; DONE at the end.
set -u
R=$(realpath -m "${1:?usage: gpu_campaign.sh OUT_DIR [DEADLINE_S] [PRESET] [DRY]}")
DEADLINE_S=${2:-1500}
PRESET=${3:-cpu}
DRY=${4:-0}
TASK=${CAMPAIGN_TASK:-block-insertion}
REPO=$(pwd)
WORK=${CAMPAIGN_WORK:-$R/work}  # run directories with checkpoints and demo data: not results
mkdir -p "$R/runs" "$WORK"
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1
export HCLM_JAX_CACHE=${HCLM_JAX_CACHE:-/tmp/jaxcache}
export PYTHONPATH=${PYTHONPATH:-$REPO}
T0=$(date +%s)
now() { echo $(( $(date +%s) - T0 )); }
log() { echo "[$(now) s] $*" | tee -a "$R/campaign.log"; }
left() { echo $(( DEADLINE_S - $(now) )); }
minutes() { python3 -c "print(round(max($1, 30) / 60, 2))"; }
ALL_JOBS=bench_train,bench_env,bc,hclm,pp_random_push,bc_transporter
JOBS=${CAMPAIGN_JOBS:-$ALL_JOBS}
for j in ${JOBS//,/ }; do
  case ",$ALL_JOBS," in *",$j,"*) ;; *)
    echo "CAMPAIGN_JOBS: unknown job '$j'; jobs: $ALL_JOBS" >&2; exit 2 ;; esac
done
wanted() { case ",$JOBS," in *",$1,"*) return 0 ;; *) return 1 ;; esac; }
# job NAME NEED_S LIMIT_S CMD...: runs CMD in $WORK if NAME is in $CAMPAIGN_JOBS and at least
# NEED_S seconds are left, under min(LIMIT_S, time left); logs to $R/NAME.log.
job() {
  local name=$1 need=$2 limit=$3; shift 3
  if ! wanted "$name"; then log "skip $name: not in CAMPAIGN_JOBS"; return 1; fi
  local l; l=$(left)
  if [ "$l" -lt "$need" ]; then log "skip $name: $l s left, needs $need"; return 1; fi
  [ "$limit" -gt "$l" ] && limit=$l
  log "start $name (limit $limit s): $*"
  (cd "$WORK" && timeout -k 10 "$limit" "$@") > "$R/$name.log" 2>&1
  local rc=$?
  log "end $name rc=$rc"
  return $rc
}
keep() {  # keep RUN_DIR NAME: the small files of a run into $R/runs/NAME
  mkdir -p "$R/runs/$2"
  for f in results.json metrics.jsonl learning_curve.png; do
    [ -f "$WORK/$1/$f" ] && cp "$WORK/$1/$f" "$R/runs/$2/"
  done
  return 0
}

if [ "$DRY" = 1 ]; then
  PRESET=small
  BENCH_ENV=(--batch-sizes 1 --iters 1)
  BENCH_TRAIN=(--presets small --algorithms bc-transporter --iters 1)
  BC=(--steps 2 --eval-every 2 --eval-episodes 1 --test-episodes 1)
  HCLM=(--epochs 1 --eval-episodes 1 --test-episodes 1)
  EVAL=(--episodes 1 --batch-size 1)
  NEED_TRAIN=20
else
  BENCH_ENV=(--batch-sizes 1,256,4096 --iters 2)
  # the update modes the training runs use (the "all" rows are CPU-only comparisons); acting
  # at the preset's act_chunk only (act_chunk 0 at 64 full-size worlds ran out of memory on an
  # H200 and an H100, and its compile took 4 of the H100 lease's 8 benchmark minutes); HCLM
  # first (its rate is the one a lease must measure), both push-map modes (push-transitions
  # runs its transitions one at a time, batch all at once; on an H200 batch ran 11.3
  # updates/s against 4.89, 2026-12-22, so batch is every preset's now)
  BENCH_TRAIN=(--presets "${CAMPAIGN_BENCH_PRESETS:-$PRESET}" --online-rotations touched
               --algorithms hclm,bc-two-stream --push-maps batch,push-transitions --iters 5
               --act-chunks preset)
  # no untrained-network comparison: an H100 lease (2026-12-22) killed BC while it ran, after
  # the test, so no results.json came back and HCLM had no option
  BC=(--set compare_untrained=false)
  HCLM=()
  EVAL=(--episodes 100 --batch-size 50)
  NEED_TRAIN=240
fi

{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null; python3 -c \
  'import jax, mujoco, flax; print("jax", jax.__version__, "mujoco", mujoco.__version__, "flax", flax.__version__, jax.devices())'; \
  nproc; } > "$R/machine.txt" 2>&1
log "machine: $(tr '\n' ' ' < "$R/machine.txt")"
log "deadline $DEADLINE_S s, preset $PRESET, dry run $DRY"

job bench_train 60 480 python3 -m experiments.bench --what train "${BENCH_TRAIN[@]}" \
  --out "$R/bench_train.jsonl" --profile "$R/profile"
# Perfetto traces (.trace.json.gz) stay; XLA's raw xplane files go when too big to bring back
find "$R/profile" -name '*.xplane.pb' -size +8M -delete 2>/dev/null
job bench_env 60 200 python3 -m experiments.bench --what env "${BENCH_ENV[@]}" \
  --out "$R/bench_env.jsonl"

# Training: a third of what is left for BC, the rest for HCLM (its test and the Pick&Place-only
# comparison need about 5 minutes at the cpu preset on a GPU). BC's --time-budget counts from
# its first update, so the job's limit leaves about 7.5 minutes beyond it: demo collection
# (145 s on an H200, mostly compiling) and the last validation and test (each new rollout
# program compiled in about 2 minutes there; a default-preset BC run given only the budget
# plus 3.5 minutes was killed while validating, 2026-12-21).
bc_s=$(( $(left) / 3 ))
job bc "$NEED_TRAIN" $(( bc_s + 120 )) python3 -m experiments.train --task $TASK \
  --method two-stream --preset "$PRESET" --run-dir runs/$TASK-two-stream \
  --time-budget "$(minutes $(( bc_s - 330 )))" --no-progress "${BC[@]}"
keep runs/$TASK-two-stream bc-two-stream-$TASK
if [ -f "$WORK/runs/$TASK-two-stream/results.json" ]; then
  hclm_s=$(( $(left) - 240 ))
  job hclm "$NEED_TRAIN" $(( hclm_s + 180 )) python3 -m experiments.train \
    --task cluttered-$TASK --preset "$PRESET" \
    --option-checkpoint runs/$TASK-two-stream --run-dir runs/cluttered-$TASK-hclm \
    --time-budget "$(minutes $(( hclm_s - 300 )))" --no-progress "${HCLM[@]}"
  keep runs/cluttered-$TASK-hclm hclm-cluttered-$TASK
  job pp_random_push 30 300 python3 -m experiments.evaluate --task cluttered-$TASK \
    --checkpoint runs/$TASK-two-stream --policy pp-random-push "${EVAL[@]}" \
    --out "$R/runs/pp-random-push-cluttered-$TASK.json"
else
  log "skip hclm and pp_random_push: no BC option (see $R/bc.log)"
fi
job bc_transporter "$NEED_TRAIN" $(( $(left) - 10 )) python3 -m experiments.train \
  --task $TASK --method transporter --preset "$PRESET" \
  --run-dir runs/$TASK-transporter --time-budget "$(minutes $(( $(left) - 150 )))" \
  --no-progress "${BC[@]}"
keep runs/$TASK-transporter bc-transporter-$TASK
log "all jobs ended"
touch "$R/DONE"
