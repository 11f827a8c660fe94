#!/usr/bin/env bash
# Make this checkout runnable on a fresh machine: system libraries (apt-get), a virtual environment in .venv,
# and seafloor installed into it (editable). Safe to run again: it only does what is missing.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# Shared libraries that the wheels of open3d (libusb, GL, EGL, X11) and OpenCV/pymeshlab (gomp) load.
need=()
for pair in libusb-1.0.so.0:libusb-1.0-0 libGL.so.1:libgl1 libEGL.so.1:libegl1 libgomp.so.1:libgomp1 \
            libX11.so.6:libx11-6 libglib-2.0.so.0:libglib2.0-0; do
  lib=${pair%%:*}; pkg=${pair##*:}
  /sbin/ldconfig -p 2>/dev/null | grep -q "$lib" || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  echo "bootstrap: installing system packages: ${need[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
fi

# Debian's chromium: the browser the viewer's tests drive (playwright, headless, WebGL on SwiftShader).
if [ ! -x /usr/bin/chromium ]; then
  echo "bootstrap: installing chromium (Debian package)"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends chromium
fi

# The viewer's bundle (three.js, 3d-tiles-renderer, proj4, by esbuild from the npm registry): built here, at install
# time, so that the page works offline at sea. viewer/static/viewer.js is committed, so this only runs when its
# sources are newer (or it is missing) and npm is there.
bundle=viewer/static/viewer.js
if [ ! -f "$bundle" ] || [ -n "$(find viewer/web/src viewer/web/package.json viewer/web/package-lock.json -newer "$bundle" 2>/dev/null | head -1)" ]; then
  if command -v npm >/dev/null 2>&1; then
    echo "bootstrap: building the viewer bundle (npm ci && npm run build in viewer/web)"
    (cd viewer/web && npm ci --no-audit --no-fund && npm run build)
  else
    echo "bootstrap: npm not found; the viewer keeps its committed bundle $bundle" >&2
  fi
fi

PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "bootstrap: seafloor needs Python 3.11 or newer; $PY is $("$PY" --version 2>&1). Set PYTHON=..." >&2
  exit 1
fi
if [ ! -x .venv/bin/python ]; then
  echo "bootstrap: creating .venv"
  "$PY" -m venv .venv
fi
# Reinstall only when the project's metadata changed since the last install.
stamp=.venv/.seafloor-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || ! .venv/bin/python -c 'import pipeline.cli' 2>/dev/null; then
  echo "bootstrap: installing seafloor and its dependencies into .venv (first time: a few minutes)"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".[test]"
  touch "$stamp"
fi
