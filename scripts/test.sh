#!/usr/bin/env bash
# The README's test command: installs what the project needs (MuJoCo from PyPI), brings up a
# one-node test Slurm cluster for the Slurm executor's tests (scripts/slurm-local.sh; where
# Debian's slurm-wlm cannot be installed, those two tests say so and skip, except in CI),
# runs every Rust test, then builds the Python package into .deps/py and runs its tests.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-mujoco.sh
if command -v slurmctld >/dev/null || [[ "$(id -u)" == 0 ]]; then
    if scripts/slurm-local.sh start; then
        eval "$(scripts/slurm-local.sh env)"
        trap 'scripts/slurm-local.sh stop' EXIT
    fi
fi
if [[ "${CI:-}" == true ]]; then
    export TRMRL_REQUIRE_SLURM=1
fi
cargo test --workspace "$@"
scripts/setup-python.sh
.deps/py/bin/python -m pytest python/tests -q
