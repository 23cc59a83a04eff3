#!/usr/bin/env bash
# The README's test command: installs what the project needs (MuJoCo from PyPI), runs every
# Rust test, then builds the Python package into .deps/py and runs its tests.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-mujoco.sh
cargo test --workspace "$@"
scripts/setup-python.sh
.deps/py/bin/python -m pytest python/tests -q
