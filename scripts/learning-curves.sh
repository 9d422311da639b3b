#!/usr/bin/env bash
# Starts, or resumes, the learning-curve suite (examples/learning_curves.rs; docs/benchmarks.md,
# "Learning curves against peers") in the background: one process per core with
# `--shard any`, each taking the next run that no other one holds, SAC's runs of each seed after
# the grid's. Every run resumes from its last checkpoint, so after an interruption (a session
# that ended, a reboot) the same command goes on where the runs stopped. Then, at any time,
# `bash scripts/learning-curves.sh --report` writes the curves and tables from what the runs
# logged so far.
#
#   bash scripts/learning-curves.sh            # start or resume (JOBS=2 processes, nice 10)
#   bash scripts/learning-curves.sh --report   # curves/ and the tables, now
#   bash scripts/learning-curves.sh --stop     # SIGTERM: each run checkpoints at its episode end
#   bash scripts/learning-curves.sh --restore  # only the restore of SNAPSHOT into OUT (below)
#   bash scripts/learning-curves.sh --final-evals  # each finished run's final policy on
#                                              # FINAL_EPISODES (100) held-out episodes (below)
#   bash scripts/learning-curves.sh --save     # the report, then the finished runs' small files,
#                                              # the unfinished ones packed, and curves/ into
#                                              # SNAPSHOT, to commit (after --stop: a run that
#                                              # checkpoints while it is packed fails the save)
#   BASE=runs/learning_curves bash scripts/learning-curves.sh --compare
#                                              # OUT's cells beside BASE's others (a rerun of
#                                              # one method or task against the suite's peers;
#                                              # BASE may list several suites, the first to
#                                              # hold a method's task gives it), in
#                                              # OUT/compare, curves/ to SNAPSHOT/compare
#
# A finished run is its small files (result.json, metrics.jsonl, config.json; a peer's
# curve.json), which `--save` copies to SNAPSHOT (docs/results/learning-curves). An unfinished
# GIRL or Dreamer run is saved whole, so that the next session resumes it instead of starting
# over: `--save` packs its latest checkpoint, replay and logs into
# SNAPSHOT/resume/<method>/<task>/seed-N.tar.gz (a few MB at the small size). Starting the suite
# first restores every finished run of SNAPSHOT that OUT lacks, then every packed run whose
# checkpoint is newer than OUT's. A SAC run is not packed (its replay file is the full 10⁶-row
# buffer, 170 MB): an unfinished one starts over.
#
# A 10-episode evaluation is the protocol, but on a sparse task it measures little (on
# finger-turn_hard an episode scores about 0 or about 1000, so its mean moves by about 100 with
# one more solved start). `--final-evals` plays each finished run's final policy on the first
# FINAL_EPISODES held-out episode seeds (the first 10 are the protocol's): `girl eval
# --episodes N` on a GIRL or Dreamer run's last checkpoint, scripts/sac_eval.py on a SAC run's
# sac.zip, into the run's final-eval.json (`girl eval`'s layout); `--save` does it first, keeps
# the file with the small files, and the report's table adds a section on them. A run without
# its checkpoint (restored from SNAPSHOT's small files) is skipped.
#
# Needs the venv with SAC: bash scripts/setup-python.sh --with-sac. SEEDS (3), STEPS (100000),
# OUT (runs/learning_curves), PEERS (sac; empty for none) and ARGS (more flags for the example)
# shape the suite; the same values must be given to every call on one OUT. The long cheetah-run
# check (docs/benchmarks.md, "Learning curves against peers"):
#   OUT=runs/cheetah_long SNAPSHOT=docs/results/cheetah-long SEEDS=1 STEPS=500000 JOBS=1 \
#     PEERS= ARGS="--tasks dmc/cheetah-run --methods girl" bash scripts/learning-curves.sh
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/learning_curves}
SEEDS=${SEEDS:-3}
STEPS=${STEPS:-100000}
JOBS=${JOBS:-2}
export VIRTUAL_ENV=${VIRTUAL_ENV:-$PWD/.venv} MUJOCO_GL=${MUJOCO_GL:-egl}
export PYO3_PYTHON=${PYO3_PYTHON:-$VIRTUAL_ENV/bin/python}
SNAPSHOT=${SNAPSHOT:-docs/results/learning-curves}
logs="$OUT/logs"
# the binary is copied out of target/, so a rebuild does not replace it under running processes
exe="$OUT/bin/learning_curves"
PEERS=${PEERS-sac}
args=(--seeds "$SEEDS" --steps "$STEPS" ${PEERS:+--peers "$PEERS"} --out "$OUT" ${ARGS:-})

# Restores into OUT what SNAPSHOT holds and OUT lacks (a fresh clone, a new machine):
restore() {
    if [ -d "$SNAPSHOT" ]; then
        mkdir -p "$OUT"
        [ -f "$OUT/grid.json" ] || [ ! -f "$SNAPSHOT/grid.json" ] || cp "$SNAPSHOT/grid.json" "$OUT/grid.json"
        # finished runs: a partial run of the same cell in OUT gives way to the finished one
        while IFS= read -r res; do
            run=$(dirname "$res")
            dst="$OUT/${run#"$SNAPSHOT"/}"
            [ -f "$dst/result.json" ] && continue
            rm -rf "$dst"
            mkdir -p "$dst"
            cp "$run"/* "$dst/"
            echo "restored ${run#"$SNAPSHOT"/}"
        done < <(find "$SNAPSHOT/runs" "$SNAPSHOT/peers" -name result.json 2>/dev/null | sort)
        # unfinished runs packed by `--save`, where OUT has no newer checkpoint of them
        while IFS= read -r pack; do
            rel=${pack#"$SNAPSHOT"/resume/}
            dst="$OUT/runs/${rel%.tar.gz}"
            [ -f "$dst/result.json" ] && continue
            theirs=$(tar -xzOf "$pack" checkpoints/LATEST)
            ours=$(cat "$dst/checkpoints/LATEST" 2>/dev/null || true)
            # names are ckpt-<zero-padded step>: string order is step order
            [ -n "$ours" ] && [[ ! "$ours" < "$theirs" ]] && continue
            rm -rf "$dst"
            mkdir -p "$dst"
            tar -xzf "$pack" -C "$dst"
            echo "restored ${rel%.tar.gz} at $theirs"
        done < <(find "$SNAPSHOT/resume" -name '*.tar.gz' 2>/dev/null | sort)
    fi
}

final_evals() {
    episodes=${FINAL_EPISODES:-100}
    cargo build --release --features gymnasium --bin girl
    while IFS= read -r res; do
        run=$(dirname "$res")
        [ -f "$run/final-eval.json" ] && continue
        if [ -f "$run/checkpoints/LATEST" ]; then
            cmd=(target/release/girl eval --run-dir "$run" --episodes "$episodes")
        elif [ -f "$run/sac.zip" ]; then
            cmd=("$VIRTUAL_ENV/bin/python" scripts/sac_eval.py --run "$run" --episodes "$episodes")
        else
            echo "skipped ${run#"$OUT"/}: no checkpoint" >&2
            continue
        fi
        # a failed evaluation is reported and skipped: it must not stop a --save
        if ! "${cmd[@]}" >"$run/final-eval.json.tmp" 2>"$run/final-eval.log"; then
            rm -f "$run/final-eval.json.tmp"
            echo "${run#"$OUT"/}: the evaluation failed, see $run/final-eval.log" >&2
            continue
        fi
        mv "$run/final-eval.json.tmp" "$run/final-eval.json"
        echo "${run#"$OUT"/}: $(grep -o '"eval_return": [-0-9.e]*' "$run/final-eval.json") over $episodes episodes"
    done < <(find "$OUT/runs" "$OUT/peers" -name result.json 2>/dev/null | sort)
}

case "${1:-}" in
--stop)
    pkill -TERM -f "$exe" && echo "asked the suite's processes to stop" || echo "none running"
    exit 0
    ;;
--restore)
    restore
    exit 0
    ;;
--final-evals)
    final_evals
    exit 0
    ;;
--compare)
    # OUT's cells beside those of BASE, one or more suites run the same way (space-separated;
    # BASE_ARGS and BASE_PEERS the last one's ARGS and PEERS): a report over links to them, in
    # OUT/compare, its curves/ copied to SNAPSHOT/compare. Cells are linked per method and task,
    # OUT's first and then each BASE in turn, the first to have a (method, task) giving it: a
    # rerun of some tasks goes beside another suite's other tasks.
    [ -n "${BASE:-}" ] || { echo "--compare needs BASE=<the other suites' OUTs>" >&2; exit 2; }
    read -r -a bases <<< "$BASE"
    for b in "${bases[@]}"; do
        [ -f "$b/grid.json" ] || { echo "no $b/grid.json: $b is not a suite's OUT" >&2; exit 1; }
    done
    [ -x "$exe" ] || { echo "no $exe: start the suite first" >&2; exit 1; }
    cmp="$OUT/compare"
    rm -rf "$cmp"
    mkdir -p "$cmp/runs" "$cmp/peers"
    cp "${bases[-1]}/grid.json" "$cmp/grid.json"
    linked=()
    for kind in runs peers; do
        for suite in "$OUT" "${bases[@]}"; do
            for src in "$suite/$kind"/*/*; do
                [ -d "$src" ] || continue
                m=$(basename "$(dirname "$src")")
                t=$(basename "$src")
                [ -e "$cmp/$kind/$m/$t" ] && continue
                mkdir -p "$cmp/$kind/$m"
                ln -s "$(realpath "$src")" "$cmp/$kind/$m/$t"
                linked+=("$m $t from $suite")
            done
        done
    done
    base_peers=${BASE_PEERS-sac}
    "$exe" --seeds "$SEEDS" --steps "$STEPS" ${base_peers:+--peers "$base_peers"} \
        --out "$cmp" ${BASE_ARGS:-} --report-only
    rm -rf "$SNAPSHOT/compare"
    mkdir -p "$SNAPSHOT/compare"
    cp -r "$cmp/curves" "$SNAPSHOT/compare/curves"
    [ ${#linked[@]} -eq 0 ] || printf 'compared %s\n' "${linked[@]}"
    echo "report in $cmp, curves in $SNAPSHOT/compare"
    exit 0
    ;;
--report | --save)
    [ -x "$exe" ] || { echo "no $exe: start the suite first" >&2; exit 1; }
    if [ "$1" = --save ]; then final_evals; fi
    "$exe" "${args[@]}" --report-only
    [ "$1" = --save ] || exit 0
    # each finished run's small files, then the curves (replaced as a whole)
    n=0
    while IFS= read -r res; do
        run=$(dirname "$res")
        dst="$SNAPSHOT/${run#"$OUT"/}"
        mkdir -p "$dst"
        for f in result.json metrics.jsonl config.json curve.json final-eval.json; do
            [ -f "$run/$f" ] && cp "$run/$f" "$dst/$f"
        done
        n=$((n + 1))
    done < <(find "$OUT/runs" "$OUT/peers" -name result.json 2>/dev/null | sort)
    mkdir -p "$SNAPSHOT"
    cp "$OUT/grid.json" "$SNAPSHOT/grid.json"
    # each unfinished run with a checkpoint, packed whole: its latest checkpoint, the replay,
    # config and metrics (the LOCK of a running process and older checkpoints stay behind)
    rm -rf "$SNAPSHOT/resume"
    p=0
    while IFS= read -r latest; do
        run=$(dirname "$(dirname "$latest")")
        [ -f "$run/result.json" ] && continue
        ckpt=$(cat "$latest")
        dst="$SNAPSHOT/resume/${run#"$OUT"/runs/}.tar.gz"
        mkdir -p "$(dirname "$dst")"
        files=(config.json metrics.jsonl checkpoints/LATEST "checkpoints/$ckpt")
        [ -d "$run/replay" ] && files+=(replay)
        tar -czf "$dst.tmp" -C "$run" "${files[@]}"
        mv "$dst.tmp" "$dst"
        echo "packed ${run#"$OUT"/} at $ckpt ($(du -h "$dst" | cut -f1))"
        p=$((p + 1))
    done < <(find "$OUT/runs" -path '*/checkpoints/LATEST' 2>/dev/null | sort)
    rm -rf "$SNAPSHOT/curves"
    cp -r "$OUT/curves" "$SNAPSHOT/curves"
    echo "saved $n finished runs, $p unfinished ones and curves/ to $SNAPSHOT"
    exit 0
    ;;
"") ;;
*)
    echo "usage: learning-curves.sh [--report | --save | --stop | --restore | --final-evals | --compare]" >&2
    exit 2
    ;;
esac

if pgrep -f "$exe" >/dev/null; then
    echo "the suite runs already ($(pgrep -fc "$exe") processes): bash $0 --report for its curves"
    exit 0
fi
"$VIRTUAL_ENV/bin/python" -c "import stable_baselines3" 2>/dev/null || {
    echo "no stable-baselines3 in $VIRTUAL_ENV: bash scripts/setup-python.sh --with-sac" >&2
    exit 1
}
restore
cargo build --release --features gymnasium --example learning_curves
mkdir -p "$logs" "$(dirname "$exe")"
cp target/release/examples/learning_curves "$exe"
for i in $(seq 0 $((JOBS - 1))); do
    nohup nice -n 10 "$exe" "${args[@]}" --shard any --quiet >>"$logs/runner-$i.log" 2>&1 &
    sleep 2 # the first takes its cell's lock before the next looks
done
echo "started $JOBS runners on $OUT (logs in $logs); bash $0 --report for the curves so far"
