#!/usr/bin/env bash
# The tests whose results depend on the CPU kernel variant, once per variant this CPU has
# (GIRL_CPU_KERNEL, docs/girl-traits.md): the fused ops' parity tests against their candle-op
# references and the golden outputs (every crate's unit tests; girl-rssm's and girl-grounding's
# integration tests) and the
# short form of the learning test (tests/train.rs). .ci/run calls it after scripts/test.sh with
# LEARNED_ON=widest: the full learning test that test.sh just ran on the widest variant already
# holds the short form's runs (the same seeds, bit for bit), so that variant's short form is
# skipped. KERNELS="scalar avx2" picks the variants by hand. Like test.sh, every part runs and the
# failures are listed at the end.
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
[ "$learned_on" = widest ] && learned_on=$widest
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
                --test dinov2_golden --test conformance --test msae_training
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
echo "== test-kernels.sh took $((SECONDS - started)) s"
if [ ${#failed[@]} -gt 0 ]; then
    echo "== FAILED:"
    printf '   %s\n' "${failed[@]}"
    exit 1
fi
echo "== every variant passed"
