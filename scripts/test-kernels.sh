#!/usr/bin/env bash
# The tests whose results depend on the CPU kernel variant, once per variant this CPU has
# (GIRL_CPU_KERNEL, docs/girl-nn.md):
# - parity: the fused ops against their candle-op references and the golden outputs (every
#   crate's unit tests, girl-rssm's and girl-grounding's integration tests);
# - learning: the short form of the learning test (tests/train.rs).
# Then the parity tests once more on an emulated CPU without AVX (qemu-user, installed from apt
# when missing; see the end of this file).
#
# .ci/run calls it after scripts/test.sh with LEARNED_ON set to the variant test.sh ran
# (`widest` unless GIRL_CPU_KERNEL forced one): the full learning test that test.sh just ran
# there holds the short form's runs (the same seeds, bit for
# bit), so that variant's short form is skipped. KERNELS="scalar avx2" picks the variants by
# hand. Like test.sh, every part runs and the failures are listed at the end.
set -uo pipefail
cd "$(dirname "$0")/.."
export CANDLE_NUM_THREADS="${CANDLE_NUM_THREADS:-1}"
flags=$(grep -m1 '^flags' /proc/cpuinfo 2>/dev/null || true)
variants="scalar"
if [[ " $flags " == *" avx2 "* && " $flags " == *" fma "* ]]; then
    variants="$variants avx2"
    [[ " $flags " == *" avx512f "* ]] && variants="$variants avx512"
fi
widest=${variants##* }
[ -n "${KERNELS:-}" ] && variants=$KERNELS
learned_on=${LEARNED_ON:-}
case "$learned_on" in widest | auto) learned_on=$widest ;; esac
echo "== kernel variants: $variants"
started=$SECONDS
failed=()
for k in $variants; do
    export GIRL_CPU_KERNEL=$k
    for part in parity learning; do
        t0=$SECONDS
        echo "== $k: $part"
        if [ $part = learning ] && [ "$k" = "$learned_on" ]; then
            echo "== $k: learning covered by test.sh's full learning test on this variant"
            continue
        fi
        if [ $part = parity ]; then
            # --workspace, as in test.sh, so that its build is reused (a -p selection
            # resolves other features and rebuilds the dependencies)
            cargo test -q --workspace --lib --no-fail-fast \
                --test gradients --test training --test dfm --test weights --test shapes \
                --test dinov2_golden --test conformance --test msae_training &&
                cargo test -q --test train fused_and_reference_paths_train_alike
        else
            cargo test -q --test train learns_native_reach_short -- --ignored
        fi
        rc=$?
        if [ $rc = 0 ]; then
            echo "== $k: $part ok ($((SECONDS - t0)) s)"
        else
            echo "== $k: $part FAILED ($((SECONDS - t0)) s)"
            failed+=("$k: $part")
        fi
    done
done

# A CPU with neither AVX2 nor FMA, emulated (qemu-x86_64 -cpu Nehalem: SSE4.2, no AVX): there the
# `gemm` crate behind candle's matmul runs its scalar kernels too, which GIRL_CPU_KERNEL cannot
# force. The parity tests only; the learning test would take hours under emulation.
# EMULATE=0 skips it; qemu-user is installed from apt when missing.
if [ "${EMULATE:-1}" = 1 ] && [ "$(uname -m)" = x86_64 ]; then
    if ! command -v qemu-x86_64 >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
        SUDO=""
        [ "$(id -u)" = 0 ] || SUDO="sudo"
        echo "== installing qemu-user (apt) for the emulated CPU without AVX"
        $SUDO apt-get update -qq >/dev/null
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends qemu-user >/dev/null
    fi
    if command -v qemu-x86_64 >/dev/null 2>&1; then
        t0=$SECONDS
        echo "== emulated CPU without AVX (qemu-x86_64 -cpu Nehalem): parity"
        if GIRL_CPU_KERNEL=scalar CARGO_TARGET_X86_64_UNKNOWN_LINUX_GNU_RUNNER="qemu-x86_64 -cpu Nehalem" \
            cargo test -q --workspace --lib --no-fail-fast \
            --test gradients --test training --test dfm --test weights --test shapes \
            --test dinov2_golden --test conformance --test msae_training; then
            echo "== emulated: parity ok ($((SECONDS - t0)) s)"
        else
            echo "== emulated: parity FAILED ($((SECONDS - t0)) s)"
            failed+=("emulated CPU without AVX: parity")
        fi
    else
        echo "== no qemu-x86_64: the emulated CPU without AVX is not tested"
    fi
fi

echo "== test-kernels.sh took $((SECONDS - started)) s"
if [ ${#failed[@]} -gt 0 ]; then
    echo "== FAILED:"
    printf '   %s\n' "${failed[@]}"
    exit 1
fi
echo "== every variant passed"
