#!/usr/bin/env bash
# Measures the learning test's protocol (tests/train.rs, `small_agent_learns_native_reach`) over
# several seeds on one CPU kernel variant, two runs at a time, through the `girl` CLI: the small
# GIRL-NoGround preset on native/reach, 500 random steps, then one 8 × 16 update per env step,
# greedy evaluation (10 held-out episodes) every 500 env steps. Runs resume where they stopped
# (checkpoints every 500 steps), so the script can be run again after an interruption.
#
#   KERNEL=scalar SEEDS="0 1 2 3" STEPS=4000 bash scripts/learning-runs.sh runs/learning
#
# Prints, per seed, the greedy return at each evaluation; docs/benchmarks.md ("Learning test")
# has the tables this made.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/learning}
KERNEL=${KERNEL:-auto}
SEEDS=${SEEDS:-0 1 2 3}
STEPS=${STEPS:-4000}
JOBS=${JOBS:-2}
PROFILE=${PROFILE:-dev}
export CANDLE_NUM_THREADS=1 GIRL_CPU_KERNEL="$KERNEL"
cargo build -q --profile "$PROFILE" --bin girl
BIN=target/$([ "$PROFILE" = dev ] && echo debug || echo "$PROFILE")/girl
mkdir -p "$OUT"
for s in $SEEDS; do echo "$s"; done | xargs -P "$JOBS" -I{} sh -c "
    '$BIN' train --env native/reach --preset no-ground --size small --seed {} \
        --steps $STEPS --prefill 500 --eval-every 500 --quiet \
        --set batch=8 --set seq=16 --set env_steps_per_update=1 --set checkpoint_every=500 \
        --run-dir '$OUT/$KERNEL-seed{}' >/dev/null 2>'$OUT/$KERNEL-seed{}.log' ||
        echo 'seed {} failed: see $OUT/$KERNEL-seed{}.log' >&2"
python3 - "$OUT" "$KERNEL" $SEEDS <<'PY'
import json, sys
out, kernel, seeds = sys.argv[1], sys.argv[2], sys.argv[3:]
for s in seeds:
    evals = []
    try:
        for line in open(f"{out}/{kernel}-seed{s}/metrics.jsonl"):
            m = json.loads(line)
            if m["kind"] == "eval":
                evals.append((int(m["metrics"].get("env_step", 0)), m["metrics"]["eval_return"]))
    except FileNotFoundError:
        pass
    print(f"{kernel} seed {s}: " + ", ".join(f"{st}: {r:.1f}" for st, r in evals))
PY
