#!/usr/bin/env bash
# The README's main command: the default experiment (online LQR, TR-SGD vs OLS-SGD, n = m = 20).
# Extra arguments go to `trmrl lqr run`.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-mujoco.sh
cargo run --release -p trmrl-cli --bin trmrl -- lqr run --out results/lqr "$@"
