#!/usr/bin/env bash
# The project's test command (README, .ci/run): every crate's unit, integration, property and
# doc tests in the debug profile (dependencies are optimised, see Cargo.toml), then the
# gymnasium bridge's tests after creating its pinned Python venv (scripts/setup-python.sh).
# Examples are built; benches are not run (clippy --all-targets builds them in CI).
#
# Every part runs even when an earlier one fails (cargo's --no-fail-fast, and each part after
# the other); the failures are listed at the end and the exit status is non-zero if any.
# GIRL_CPU_KERNEL=scalar|avx2|avx512 forces the fused CPU ops' kernel variant for the whole run
# (docs/girl-nn.md); scripts/test-kernels.sh runs the variant-sensitive tests once per
# variant this CPU has.
set -uo pipefail
cd "$(dirname "$0")/.."
# Tests run on parallel threads; candle's spinning elementwise pool would make them wait on each
# other (girl_nn::runtime, docs/girl-nn.md). Results do not depend on it.
export CANDLE_NUM_THREADS="${CANDLE_NUM_THREADS:-1}"
started=$SECONDS
failed=()
part() {
    local name=$1
    shift
    echo "== $name"
    local t0=$SECONDS
    if "$@"; then
        echo "== $name: ok ($((SECONDS - t0)) s)"
    else
        echo "== $name: FAILED ($((SECONDS - t0)) s)"
        failed+=("$name")
    fi
}

echo "== CPU kernel variant: ${GIRL_CPU_KERNEL:-auto (the widest this CPU has)}"
part "workspace tests" cargo test --workspace --no-fail-fast
# the GEMM bounds checks in a release build, where overflowing index arithmetic would wrap
part "GEMM bounds (release)" cargo test --release -p girl-nn --lib gemm::tests::huge_strides

if part "python venv (scripts/setup-python.sh)" bash scripts/setup-python.sh; then
    export VIRTUAL_ENV="$PWD/.venv" PYO3_PYTHON="$PWD/.venv/bin/python"
    export MUJOCO_GL="${MUJOCO_GL:-egl}"
    part "gymnasium bridge tests" cargo test -p girl-envs --features gymnasium --no-fail-fast
else
    failed+=("gymnasium bridge tests (not run: no venv)")
fi

echo "== test.sh took $((SECONDS - started)) s"
if [ ${#failed[@]} -gt 0 ]; then
    echo "== FAILED parts:"
    printf '   %s\n' "${failed[@]}"
    exit 1
fi
echo "== all parts passed"
