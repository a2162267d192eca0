#!/usr/bin/env bash
# Makes the robosuite side's virtual environment (default: .venv beside this script) on a
# Debian machine: Mesa's EGL for headless MuJoCo rendering, then the pinned requirements.
#   examples/mimicgen_policy/robosuite/setup.sh [VENV_DIR]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${1:-$here/.venv}"
if ! dpkg -s libegl1 libegl-mesa0 libgl1-mesa-dri >/dev/null 2>&1; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri
fi
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q --disable-pip-version-check -r "$here/requirements.txt"
MUJOCO_GL=egl "$venv/bin/python" -c "import robosuite, mujoco; print('robosuite', robosuite.__version__, 'mujoco', mujoco.__version__)"
echo "ready: $venv/bin/python"
