#!/usr/bin/env bash
# The Debian packages nistbench needs beside pip: headless OpenGL for the simulator's wrist camera (EGL through
# Mesa, OSMesa as the fallback), and Mesa's software Vulkan driver (lavapipe) so the Rerun viewer of
# `nistbench label` runs on a machine without a GPU (and headless in CI). Installs only what is missing; uses
# sudo when not root. Safe to run repeatedly.
set -euo pipefail
PACKAGES=(libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgbm1 libosmesa6 mesa-vulkan-drivers libvulkan1)
if ! command -v dpkg-query >/dev/null || ! command -v apt-get >/dev/null; then
  echo "install-system-packages: not a Debian system; install EGL (Mesa) or OSMesa yourself" >&2
  exit 0
fi
missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
SUDO=""
[ "$(id -u)" = 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "install-system-packages: installed ${missing[*]}"
