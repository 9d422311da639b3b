#!/usr/bin/env bash
# The project's test command (README, .ci/run): every crate's unit, integration, property and
# doc tests in the debug profile (dependencies are optimised, see Cargo.toml). Examples are
# built; benches are not run (clippy --all-targets builds them in CI).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace
