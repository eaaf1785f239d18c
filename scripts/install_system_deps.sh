#!/usr/bin/env bash
# System libraries needlesim needs beyond Python wheels: Mesa's EGL for MuJoCo's offscreen
# rendering on the CPU (MUJOCO_GL=egl). Installs them with apt-get only when missing.
set -euo pipefail
if ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' && ldconfig -p 2>/dev/null | grep -q 'libGLX_mesa.so.0\|libEGL_mesa.so.0'; then
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "needlesim: Mesa EGL (libEGL.so.1) is missing and apt-get is not available;" >&2
  echo "install your system's Mesa EGL package to render with MUJOCO_GL=egl." >&2
  exit 0
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
echo "needlesim: installing Mesa EGL for offscreen rendering (apt-get)"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 >/dev/null
