#!/usr/bin/env bash
# The README's test command: installs what the project needs (MuJoCo from PyPI), then runs every test.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-mujoco.sh
cargo test --workspace "$@"
