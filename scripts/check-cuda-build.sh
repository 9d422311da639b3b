#!/usr/bin/env bash
# Checks that the `cuda` feature compiles on a machine without a GPU: installs nvcc, the CUDA
# runtime headers, cuBLAS and cuRAND from PyPI's NVIDIA wheels (CUDA 13) into .venv-cuda (no
# root, no system CUDA), then builds the `girl` binary and the examples with --features cuda for compute
# capability $CUDA_COMPUTE_CAP (default 90, an H100). Not part of .ci/run (it downloads about
# 1 GB and compiles candle's CUDA kernels); docs/agent.md ("Devices") records its last result.
#
#   bash scripts/check-cuda-build.sh            # CUDA_COMPUTE_CAP=80 for an A100
set -euo pipefail
cd "$(dirname "$0")/.."
started=$SECONDS
export CUDA_COMPUTE_CAP="${CUDA_COMPUTE_CAP:-90}"
# CUDA_WHEELS=13.0 pins the toolkit to a release (its own venv): PTX from a newer nvcc than the
# driver's CUDA does not load there (scripts/gpu-check.sh --build pins the GPU machines' 13.0)
CUDA_WHEELS="${CUDA_WHEELS:-13}"
venv=.venv-cuda
[ "$CUDA_WHEELS" = 13 ] || venv=".venv-cuda-$CUDA_WHEELS"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
# PyPI's CUDA 12 nvcc wheel (nvidia-cuda-nvcc-cu12) ships ptxas only; the CUDA 13 wheels ship
# the whole compiler and share one root, nvidia/cu13 (bin/, include/, lib/)
"$venv/bin/pip" install -q --disable-pip-version-check \
    "nvidia-cuda-nvcc==$CUDA_WHEELS.*" "nvidia-cuda-runtime==$CUDA_WHEELS.*" \
    "nvidia-cublas==13.*" "nvidia-curand" "nvidia-cuda-cccl==$CUDA_WHEELS.*" \
    "nvidia-cuda-crt==$CUDA_WHEELS.*" "nvidia-nvvm==$CUDA_WHEELS.*"
site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
root="$site/nvidia/cu13"
[ -x "$root/bin/nvcc" ] || { echo "no nvcc under $root" >&2; exit 1; }
# the wheels ship versioned libraries only: the unversioned names the linker looks for
for lib in "$root/lib/"*.so.*; do
    base="${lib%%.so.*}.so"
    [ -e "$base" ] || ln -s "$(basename "$lib")" "$base"
done
[ -e "$root/lib64" ] || ln -s lib "$root/lib64"
export CUDA_ROOT="$root" CUDA_PATH="$root" CUDA_HOME="$root"
# cudarc knows CUDA up to 13.4; the 13.x headers and libraries keep its API
if [ "$CUDA_WHEELS" = 13 ]; then
    export CUDARC_CUDA_VERSION="${CUDARC_CUDA_VERSION:-13040}"
else
    v=${CUDA_WHEELS/./0}0   # 13.0 -> 13000
    export CUDARC_CUDA_VERSION="${CUDARC_CUDA_VERSION:-$v}"
fi
export PATH="$root/bin:$PATH"
export LIBRARY_PATH="$root/lib:${LIBRARY_PATH:-}" LD_LIBRARY_PATH="$root/lib:${LD_LIBRARY_PATH:-}"
# libcuda.so comes with the GPU driver, not the toolkit: on a machine without one, link against a
# stub that defines every driver function cudarc binds (no-ops, never run here)
stubs="$PWD/$venv/cuda-stubs"
if [ ! -e "$stubs/libcuda.so" ]; then
    mkdir -p "$stubs"
    cargo fetch -q
    sys=$(ls -d "${CARGO_HOME:-$HOME/.cargo}"/registry/src/*/cudarc-*/src/driver/sys | sort -V | tail -1)
    grep -ohE 'load::<_F>\("[A-Za-z0-9_]+"\)' "$sys/mod.rs" | sed -E 's/.*\("([^"]+)"\).*/void \1(void) {}/' |
        sort -u > "$stubs/libcuda.c"
    cc -shared -fPIC -o "$stubs/libcuda.so" -Wl,-soname,libcuda.so.1 "$stubs/libcuda.c"
fi
export LIBRARY_PATH="$stubs:$LIBRARY_PATH"
nvcc --version | tail -2
# `CUDA_ENV_ONLY=1 . scripts/check-cuda-build.sh`: only the environment above, for a caller
if [ "${CUDA_ENV_ONLY:-0}" = 1 ]; then
    return 0 2>/dev/null || exit 0
fi
echo "== cargo build --release --features cuda (compute capability $CUDA_COMPUTE_CAP)"
cargo build --release --features cuda --bin girl --examples
echo "== ok: the cuda build compiles ($((SECONDS - started)) s)"
