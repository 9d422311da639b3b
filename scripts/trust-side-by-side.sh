#!/usr/bin/env bash
# The side-by-side of issue 16 at CPU scale: GIRL (controller) vs GIRL-Literal (the paper's dual
# update as written) vs GIRL-FixedBeta vs Dreamer on native/reach, native/reacher and
# dmc/cheetah-run (through the gymnasium bridge), seeds 0-2, 4 000 env steps each (500 random,
# then one 8 × 16 update per 2 env steps), returns and DFM with girl-eval's intervals.
#
#   bash scripts/trust-side-by-side.sh [OUT]        # default runs/trust-side-by-side
#
# Two shards run at once, one per core. The grid resumes: finished cells are read back,
# unfinished ones continue from their last checkpoint, so the script can be run again after an
# interruption; the report (table.md, SCORES.json, dfm.svg) is rewritten from the finished cells.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/trust-side-by-side}
export VIRTUAL_ENV=${VIRTUAL_ENV:-$PWD/.venv} MUJOCO_GL=${MUJOCO_GL:-egl} CANDLE_NUM_THREADS=1
cargo build -q --release --features gymnasium --example ablations
BIN=target/release/examples/ablations
ARGS=(--methods girl,girl-literal,fixed-beta,dreamer
      --tasks native/reach,native/reacher,dmc/cheetah-run
      --seeds 3 --steps 4000 --prefill 500 --eval-episodes 5
      --set batch=8 --set seq=16 --set env_steps_per_update=2 --set checkpoint_every=500
      --out "$OUT" --quiet)
"$BIN" "${ARGS[@]}" --shard 0/2 > "$OUT.shard0.log" 2>&1 &
"$BIN" "${ARGS[@]}" --shard 1/2 > "$OUT.shard1.log" 2>&1 &
wait
"$BIN" "${ARGS[@]}" --report-only
