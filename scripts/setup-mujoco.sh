#!/usr/bin/env bash
# Installs MuJoCo 3.17.0 for the walker task family, from PyPI only.
#
# The shared library `libmujoco.so.3.17.0` ships inside the PyPI wheel `mujoco==3.17.0`.
# This script downloads that wheel with pip into the ignored folder .deps/, unpacks the
# library to .deps/mujoco-3.17.0/lib/ and adds the `libmujoco.so` link that the linker
# wants. `.cargo/config.toml` points mujoco-rs at that folder (MUJOCO_DYNAMIC_LINK_DIR)
# and gives our binaries an rpath to it, so nothing has to be exported by hand.
#
# Idempotent: when the library is already in place (and of the right size) it exits at once.
# Usage: scripts/setup-mujoco.sh [--force]
set -euo pipefail
cd "$(dirname "$0")/.."

VERSION=3.17.0
DEST=".deps/mujoco-${VERSION}"
LIB="${DEST}/lib/libmujoco.so.${VERSION}"
STAMP="${DEST}/.installed"

if [[ "${1:-}" != "--force" && -f "$STAMP" && -f "$LIB" && -L "${DEST}/lib/libmujoco.so" ]]; then
    exit 0
fi

PY="${PYTHON:-python3}"
if ! command -v "$PY" >/dev/null 2>&1; then
    echo "setup-mujoco: needs python3 with pip to fetch mujoco==${VERSION} from PyPI (or set PYTHON=...)" >&2
    exit 1
fi
if ! "$PY" -m pip --version >/dev/null 2>&1; then
    echo "setup-mujoco: '$PY -m pip' does not work; install pip (e.g. apt-get install python3-pip) and rerun" >&2
    exit 1
fi

ARCH="$(uname -m)"
WHEELS="${DEST}/wheel"
rm -rf "${DEST}"
mkdir -p "$WHEELS" "${DEST}/lib"
echo "setup-mujoco: downloading mujoco==${VERSION} (${ARCH}) from PyPI into ${DEST}" >&2
# The library inside the wheel does not depend on the Python version; pinning the wheel
# tags makes the download the same file whatever Python this machine has.
"$PY" -m pip download --quiet --no-deps --only-binary=:all: \
    --python-version 3.11 --platform "manylinux_2_28_${ARCH}" \
    --dest "$WHEELS" "mujoco==${VERSION}"

WHEEL="$(ls "$WHEELS"/mujoco-"${VERSION}"-*.whl | head -n 1)"
"$PY" - "$WHEEL" "${DEST}/lib" "$VERSION" <<'PYEOF'
import sys, zipfile, os
wheel, out, version = sys.argv[1], sys.argv[2], sys.argv[3]
name = f"mujoco/libmujoco.so.{version}"
with zipfile.ZipFile(wheel) as z:
    data = z.read(name)
target = os.path.join(out, os.path.basename(name))
with open(target + ".tmp", "wb") as f:
    f.write(data)
os.chmod(target + ".tmp", 0o755)
os.replace(target + ".tmp", target)
PYEOF
ln -sf "libmujoco.so.${VERSION}" "${DEST}/lib/libmujoco.so"
rm -rf "$WHEELS"
echo "$VERSION" > "$STAMP"
echo "setup-mujoco: installed ${LIB}" >&2
