#!/usr/bin/env bash
# The README's main command: the default experiment (online LQR, TR-SGD vs OLS-SGD, n = m = 20).
# Extra arguments go to `trmrl lqr run`.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-mujoco.sh
# The dev profile builds dependencies (and the LQR crate) optimized, and shares its
# build with the test command, so the first run does not compile everything twice.
cargo run -p trmrl-cli --bin trmrl -- lqr run --out results/lqr "$@"
