#!/usr/bin/env bash
# The GPU check (docs/agent.md, "Devices"): one short script for a machine with an NVIDIA GPU.
# It runs the device test (seeded GIRL and Dreamer-preset training on the GPU against the CPU's
# reference path, every weight compared, then a resume of the GPU run's checkpoint on the CPU)
# and times the paper-size iteration on the GPU: baseline and GIRL with state observations
# beside the PyTorch reference of the same iteration on the same GPU (scripts/iteration_torch.py,
# `wall_clock --bench`), and the pixel variants (64×64 frames). It prints the ratios and the
# targets: a GIRL paper-batch iteration at most 150 ms on an H100 and at most PyTorch's time.
#
# The GPU machines this project is lent have CUDA, PyTorch and no Rust toolchain or network, so
# the programs are built here first and carried:
#
#   bash scripts/gpu-check.sh --build        # here, no GPU needed: a cuda build (CUDA 13.0 wheels,
#                                            # the GPU machines' driver), stripped, into gpu-check/
#   bash scripts/gpu-check.sh                # there, in the checkout, with gpu-check/ carried
#   bash scripts/gpu-check.sh --build --cpu  # a CPU build of the same programs, to try the runner
#   GIRL_GPU=cpu bash scripts/gpu-check.sh   #   here (timings then compare CPU with CPU)
#
# On a machine with cargo and a GPU, `bash scripts/gpu-check.sh` builds first when gpu-check/ is
# missing. Output: the terminal and $OUT (else gpu-check/out): summary.txt, tests.txt,
# bench-state.md, pixels.txt. GIRL_GPU picks the device (default cuda:0), CUDA_COMPUTE_CAP the
# build's target (default 90: H100/H200), GIRL_CHECK_SIZE (paper) and GIRL_CHECK_ROUNDS (3) the
# timings' model size and rounds. Not part of .ci/run (CI has no GPU).
set -uo pipefail
cd "$(dirname "$0")/.."
bin=gpu-check

build() {
    local features=(--features cuda) target=target/cuda
    if [ "${1:-}" = --cpu ]; then
        features=()
        target=target/release
    else
        # the toolchain from PyPI's wheels, as check-cuda-build.sh sets it up
        CUDA_WHEELS="${CUDA_WHEELS:-13.0}" CUDA_ENV_ONLY=1 . scripts/check-cuda-build.sh || return 1
        set +e # check-cuda-build.sh's -e would end the runner at its first failed check
    fi
    export CARGO_TARGET_DIR=$target
    echo "== building the check's programs (${features[*]:-cpu}) into $bin/"
    cargo build --release "${features[@]}" --example wall_clock || return 1
    local tests
    tests=$(cargo test --release "${features[@]}" --test train --no-run --message-format=json |
        python3 -c 'import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == "train" and m.get("executable"):
        print(m["executable"])') || return 1
    mkdir -p "$bin"
    cp "$target/release/examples/wall_clock" "$bin/wall_clock"
    cp "$tests" "$bin/train-tests"
    strip "$bin/wall_clock" "$bin/train-tests"
    # candle's CUDA kernels ride in the binaries as PTX text: about 62 MB each stripped, 7.5 MB
    # with xz, which brings both under the device tool's 64 MiB
    rm -f "$bin"/*.xz
    xz -9 -T0 "$bin/wall_clock" "$bin/train-tests" || return 1
    du -h "$bin"/*.xz
    echo "== carry $bin/ to the GPU machine (the device tool's carry: [\"$bin\"])"
}

if [ "${1:-}" = --build ]; then
    build "${2:-}"
    exit $?
fi

dev=${GIRL_GPU:-cuda:0}
size=${GIRL_CHECK_SIZE:-paper}
rounds=${GIRL_CHECK_ROUNDS:-3}
out=${OUT:-$bin/out}
mkdir -p "$out"
summary="$out/summary.txt"
: >"$summary"
note() { echo "== $*" | tee -a "$summary"; }
failed=0

if command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi --query-gpu=name,compute_cap,memory.total,driver_version --format=csv | tee -a "$summary"
fi
# the carried programs are unpacked outside the checkout (gpu-check/ keeps only the .xz files,
# which is what fits the carry)
exe=$bin
if [ -f "$bin/wall_clock.xz" ] && [ -f "$bin/train-tests.xz" ]; then
    exe=${TMPDIR:-/tmp}/girl-gpu-check
    mkdir -p "$exe"
    for p in wall_clock train-tests; do
        xz -dc "$bin/$p.xz" >"$exe/$p" 2>/dev/null ||
            python3 -c 'import lzma, shutil, sys; shutil.copyfileobj(lzma.open(sys.argv[1]), open(sys.argv[2], "wb"))' \
                "$bin/$p.xz" "$exe/$p"
        chmod +x "$exe/$p"
    done
fi
if [ ! -x "$exe/wall_clock" ] || [ ! -x "$exe/train-tests" ]; then
    command -v cargo >/dev/null 2>&1 || {
        note "no $bin/ programs and no cargo here: run 'bash scripts/gpu-check.sh --build' where cargo is, and carry $bin/"
        exit 2
    }
    build || exit 1
    exec bash "$0" # again, with the programs built
fi
# the CUDA libraries the build links (cuBLAS, cuRAND, NVRTC): the system's toolkit and the
# NVIDIA wheels of the machine's Python (its PyTorch brings them)
libs=""
for d in /usr/local/cuda/lib64 /usr/local/cuda/lib; do
    [ -d "$d" ] && libs="$libs:$d"
done
py_libs=$(python3 -c 'import glob, os, site
dirs = set()
for s in site.getsitepackages():
    for p in glob.glob(os.path.join(s, "nvidia", "**", "lib*", "*.so*"), recursive=True):
        dirs.add(os.path.dirname(p))
print(":".join(sorted(dirs)))' 2>/dev/null)
export LD_LIBRARY_PATH="${LD_LIBRARY_PATH:-}$libs${py_libs:+:$py_libs}"

note "device $dev"
# 1. the device test
note "test: fused_and_reference_paths_train_alike on $dev"
if GIRL_TEST_DEVICE=$dev "$exe/train-tests" fused_and_reference_paths_train_alike --nocapture \
    >"$out/tests.txt" 2>&1; then
    note "test passed"
else
    note "test FAILED (tests.txt)"
    failed=1
fi
grep -h "largest relative difference" "$out/tests.txt" | tee -a "$summary"

# 2. state observations against PyTorch on the same device
torch_py=${GIRL_TORCH_PYTHON:-python3}
if "$torch_py" -c "import torch, sys; sys.exit(0 if '$dev' == 'cpu' or torch.cuda.is_available() else 1)" 2>/dev/null; then
    note "$size size, state: ours against PyTorch ($torch_py) on $dev"
    if GIRL_TORCH_PYTHON=$torch_py "$exe/wall_clock" --device "$dev" --size "$size" --bench \
        --rounds "$rounds" --iters 3 --warmup 1 >"$out/bench-state.md" 2>"$out/bench-state.log"; then
        cat "$out/bench-state.md" | tee -a "$summary"
        # the GIRL row: | GIRL | ours ms | PyTorch ms | ratio | ...
        awk -F'|' '$2 ~ /GIRL/ {
            ours = $3 + 0; torch = $4 + 0
            printf "== target: GIRL iteration %.0f ms (≤ 150 ms on an H100: %s), ≤ PyTorch'"'"'s %.0f ms: %s\n",
                ours, (ours <= 150 ? "met" : "not met"), torch, (ours <= torch ? "met" : "not met")
        }' "$out/bench-state.md" | tee -a "$summary"
    else
        note "bench FAILED (bench-state.log)"
        tail -5 "$out/bench-state.log" | tee -a "$summary"
        failed=1
    fi
else
    note "no PyTorch with a GPU in $torch_py: state timings without the reference"
    "$exe/wall_clock" --device "$dev" --size "$size" --iters 3 --warmup 1 \
        >"$out/bench-state.md" 2>&1 || failed=1
    tee -a "$summary" <"$out/bench-state.md"
fi

# 3. pixels (no PyTorch reference of the pixel iteration): ours per variant and component
note "$size size, 64×64 pixels on $dev"
if "$exe/wall_clock" --device "$dev" --size "$size" --obs pixels --iters 3 --warmup 1 \
    --dinov2-weights girl-grounding/tests/fixtures/dinov2_tiny/model.safetensors \
    >"$out/pixels.txt" 2>&1; then
    tee -a "$summary" <"$out/pixels.txt"
else
    note "pixels FAILED (pixels.txt)"
    tail -5 "$out/pixels.txt" | tee -a "$summary"
    failed=1
fi
note "done (failed=$failed); files in $out"
exit $failed
