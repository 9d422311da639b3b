#!/usr/bin/env bash
# A grid (girl::grid: the ablations, dmc or adroit example) as a Slurm job array: array task I
# of N runs shard I/N into one shared --out directory. Every cell resumes from its checkpoint,
# so a requeued or preempted task continues where it stopped: Slurm sends SIGTERM before the
# time limit (--signal), the trainer checkpoints at the end of its episode and exits cleanly,
# and --requeue puts the task back in the queue.
#
#   N=40 EXAMPLE=dmc OUT=/shared/grids/dmc \
#     sbatch --array=0-$((N - 1)) scripts/slurm/grid.sbatch --paper --dinov2-weights /shared/dinov2/model.safetensors
#
# then, when every task has finished (or as a dependent job: sbatch --dependency=afterany:JOBID ...):
#
#   cargo run --release --features gymnasium --example dmc -- --paper --out /shared/grids/dmc --report-only
#
# Environment: EXAMPLE (ablations, dmc, adroit; default dmc), OUT (the grid's directory, on a file
# system every node sees), FEATURES (cargo features; default "gymnasium", add "cuda" for GPUs),
# DEVICE (cpu or cuda; with cuda every run gets --set device=cuda:0, the task's one GPU).
# Arguments after the script are passed to the example (the grid's flags; --help lists them).
# The same grid spec must be given to every task and to the report: --shard I/N deals the cells
# by their place in the grid (grid.json refuses other settings; other axes rewrite it).
#SBATCH --job-name=girl-grid
#SBATCH --requeue
#SBATCH --signal=B:TERM@300
#SBATCH --time=24:00:00
#SBATCH --cpus-per-task=8
#SBATCH --mem=32G
#SBATCH --output=girl-grid-%A_%a.log
# one GPU per task for DEVICE=cuda: submit with --gres=gpu:1
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?submit with sbatch --array=0-(N-1)}"
: "${SLURM_ARRAY_TASK_COUNT:?submit with sbatch --array=0-(N-1)}"
EXAMPLE=${EXAMPLE:-dmc}
OUT=${OUT:?set OUT to the grid directory on a shared file system}
FEATURES=${FEATURES:-gymnasium}
DEVICE=${DEVICE:-cpu}
cd "${SLURM_SUBMIT_DIR:-$(dirname "$0")/../..}"
if [[ "$FEATURES" == *gymnasium* ]]; then
    export VIRTUAL_ENV="$PWD/.venv" MUJOCO_GL="${MUJOCO_GL:-egl}"
fi
export CANDLE_NUM_THREADS="${CANDLE_NUM_THREADS:-${SLURM_CPUS_PER_TASK:-1}}"
extra=()
[ "$DEVICE" = cuda ] && extra+=(--set device=cuda:0)
shard="$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT"
echo "girl grid: example $EXAMPLE, shard $shard, out $OUT, device $DEVICE"
# exec, so that Slurm's SIGTERM reaches the trainer, which checkpoints and exits 0
exec cargo run --release --features "$FEATURES" --example "$EXAMPLE" -- \
    --out "$OUT" --shard "$shard" --quiet "${extra[@]}" "$@"
