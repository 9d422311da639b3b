#!/usr/bin/env bash
# Checks that the `cuda` feature compiles on a machine without a GPU: installs nvcc, the CUDA
# runtime headers, cuBLAS and cuRAND from PyPI's NVIDIA wheels into .venv-cuda (no root, no
# system CUDA), then builds the `girl` binary and the examples with --features cuda for compute
# capability $CUDA_COMPUTE_CAP (default 90, an H100). Not part of .ci/run (it downloads about
# 1 GB and compiles candle's CUDA kernels); docs/agent.md ("Devices") records its last result.
#
#   bash scripts/check-cuda-build.sh            # CUDA_COMPUTE_CAP=80 for an A100
set -euo pipefail
cd "$(dirname "$0")/.."
started=$SECONDS
export CUDA_COMPUTE_CAP="${CUDA_COMPUTE_CAP:-90}"
venv=.venv-cuda
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/pip" install -q --disable-pip-version-check \
    "nvidia-cuda-nvcc-cu12==12.*" "nvidia-cuda-runtime-cu12==12.*" \
    "nvidia-cublas-cu12==12.*" "nvidia-curand-cu12==12.*" "nvidia-cuda-cccl-cu12==12.*"
site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
nv="$site/nvidia"
# one CUDA root as the build scripts expect it: bin/nvcc, include/, lib64/ (the wheels split
# them by component)
root="$PWD/$venv/cuda-root"
rm -rf "$root" && mkdir -p "$root/bin" "$root/include" "$root/lib64"
for comp in cuda_nvcc cuda_runtime cublas curand cuda_cccl; do
    [ -d "$nv/$comp/bin" ] && ln -sf "$nv/$comp/bin/"* "$root/bin/"
    [ -d "$nv/$comp/include" ] && cp -rs "$nv/$comp/include/." "$root/include/" 2>/dev/null || true
    [ -d "$nv/$comp/lib" ] && ln -sf "$nv/$comp/lib/"* "$root/lib64/"
done
# the wheels ship versioned libraries only: the unversioned names the linker looks for
for lib in "$root/lib64/"*.so.*; do
    base="${lib%%.so.*}.so"
    [ -e "$base" ] || ln -s "$(basename "$lib")" "$base"
done
[ -d "$nv/cuda_nvcc/nvvm" ] && ln -sfn "$nv/cuda_nvcc/nvvm" "$root/nvvm"
export CUDA_ROOT="$root" CUDA_PATH="$root" CUDA_HOME="$root"
export PATH="$root/bin:$PATH"
export LIBRARY_PATH="$root/lib64:${LIBRARY_PATH:-}" LD_LIBRARY_PATH="$root/lib64:${LD_LIBRARY_PATH:-}"
nvcc --version | tail -2
echo "== cargo build --release --features cuda (compute capability $CUDA_COMPUTE_CAP)"
cargo build --release --features cuda --bin girl --examples
echo "== ok: the cuda build compiles ($((SECONDS - started)) s)"
