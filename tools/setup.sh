#!/usr/bin/env bash
# Idempotent set-up for a fresh Debian 12 machine: Debian's FEniCSx stack,
# a venv that sees it, and an editable install of this package that never lets
# pip touch numpy/petsc4py/dolfinx. A no-op (well under 10 s) when all is in place.
set -euo pipefail
cd "$(dirname "$0")/.."

DEB_PKGS="python3-dolfinx python3-gmsh python3-scipy python3-matplotlib python3-pytest
python3-hypothesis python3-pytest-xdist python3-tqdm python3-tomli-w python3-mpmath python3-numba python3-venv python3-pip python3-setuptools
python3-mypy mpi-default-bin hdf5-tools"

missing=""
for p in $DEB_PKGS; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  echo "setup: installing Debian packages:$missing"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv on Debian's /usr/bin/python3"
  /usr/bin/python3 -m venv --system-site-packages .venv
fi

stamp=.venv/.needle-dolfinx-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: editable install of needle-dolfinx (no dependencies from PyPI)"
  .venv/bin/python -m pip install --quiet --no-deps --no-build-isolation -e . 2>&1 \
    | grep -v -i "distutils" || true
  .venv/bin/python -c "import needle_dolfinx, dolfinx" && touch "$stamp"
fi
# ruff (make lint) is on PyPI only: a self-contained binary that touches no other package.
# Optional: make test does not need it, so a machine without network still tests.
if [ ! -x .venv/bin/ruff ]; then
  .venv/bin/python -m pip install --quiet --no-deps --timeout 10 --retries 0 ruff 2>/dev/null \
    || echo "setup: ruff not installed (make lint needs it)"
fi
