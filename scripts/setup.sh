#!/usr/bin/env bash
# Set up FullFormer on a fresh Debian machine: system libraries, a virtual environment, and the toolkit.
#   VENV=.venv (default)         where the environment goes
#   TORCH_SPEC="torch==2.13.0"   the torch to install first (CPU wheel here). GPU users: install a CUDA build
#                                of torch into the venv first (see README, "GPU"), then run this script with
#                                TORCH_SPEC="" so it keeps yours.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
TORCH_SPEC="${TORCH_SPEC-torch==2.13.0}"
PYTHON="${PYTHON:-python3.11}"
command -v "$PYTHON" >/dev/null || PYTHON=python3

# System libraries: open3d needs libusb-1.0-0; bpy (Blender as a module) needs X11/GL client libraries
# even headless. Only missing ones are installed.
need=()
for pkg in libusb-1.0-0 libgl1 libegl1 libxi6 libxxf86vm1 libxfixes3 libxrender1 libxkbcommon0 libsm6 libgomp1; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "[setup] apt-get install ${need[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
  else
    echo "[setup] missing system packages (install them as root): ${need[*]}" >&2
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating $VENV with $("$PYTHON" --version)"
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip
# torch first and pinned, so that no other requirement can pull a multi-GB CUDA build.
if [ -n "$TORCH_SPEC" ]; then
  "$VENV/bin/python" -m pip install -q "$TORCH_SPEC"
fi
# dask: the optional `--scheduler` extra, installed here so the test suite runs its cluster tests
"$VENV/bin/python" -m pip install -q -e ".[dev,dask]"
"$VENV/bin/python" - <<'PY'
import bpy  # noqa: F401  (import bpy before pymeshlab: both ship libembree)
import numpy, torch, trimesh, open3d, pymeshlab, distributed  # noqa: F401
print(f"[setup] ok: numpy {numpy.__version__}, torch {torch.__version__} (cuda={torch.cuda.is_available()}), "
      f"bpy {bpy.app.version_string}, open3d {open3d.__version__}, trimesh {trimesh.__version__}")
PY
touch "$VENV/.installed"
