#!/usr/bin/env bash
# Builds the Python package (python/) into the virtual environment .deps/py (ignored by git):
# creates it with the pinned packages of python/requirements-test.txt from PyPI, then builds
# the Rust extension with maturin (release profile, target/python) and installs it there.
# Idempotent: the environment is made once (again when the requirements change) and the
# extension is rebuilt only when its sources changed (cargo decides).
# Usage: scripts/setup-python.sh            then  .deps/py/bin/python -c "import trmrl"
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-mujoco.sh

PY="${PYTHON:-python3}"
VENV=.deps/py
REQ=python/requirements-test.txt
STAMP="$VENV/.requirements"
if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
    echo "setup-python: needs python3 >= 3.10 with venv and pip (or set PYTHON=...)" >&2
    exit 1
fi
if [[ ! -x "$VENV/bin/python" ]] || ! cmp -s "$REQ" "$STAMP"; then
    echo "setup-python: making $VENV with $(tr '\n' ' ' < <(grep -v '^#' "$REQ"))" >&2
    rm -rf "$VENV"
    "$PY" -m venv "$VENV" || {
        echo "setup-python: '$PY -m venv' failed; install the venv module (e.g. apt-get install python3-venv)" >&2
        exit 1
    }
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -r "$REQ"
    cp "$REQ" "$STAMP"
fi
export VIRTUAL_ENV="$PWD/$VENV"
export PATH="$VIRTUAL_ENV/bin:$PATH"
export CARGO_TARGET_DIR="$PWD/target/python"
(cd python && maturin develop --release --quiet)
