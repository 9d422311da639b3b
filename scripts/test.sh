#!/usr/bin/env bash
# The project's test command (README, .ci/run): every crate's unit, integration, property and
# doc tests in the debug profile (dependencies are optimised, see Cargo.toml), then the
# gymnasium bridge's tests after creating its pinned Python venv (scripts/setup-python.sh).
# Examples are built; benches are not run (clippy --all-targets builds them in CI).
set -euo pipefail
cd "$(dirname "$0")/.."
# Tests run on parallel threads; candle's spinning elementwise pool would make them wait on each
# other (girl_traits::runtime, docs/girl-traits.md). Results do not depend on it.
export CANDLE_NUM_THREADS="${CANDLE_NUM_THREADS:-1}"
cargo test --workspace

bash scripts/setup-python.sh
export VIRTUAL_ENV="$PWD/.venv" PYO3_PYTHON="$PWD/.venv/bin/python"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
cargo test -p girl-envs --features gymnasium
