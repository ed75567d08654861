#!/usr/bin/env bash
# The Debian packages nistbench needs beside pip: headless OpenGL for the simulator's wrist camera (EGL through
# Mesa, OSMesa as the fallback), and Mesa's software Vulkan driver (lavapipe) so the Rerun viewer of
# `nistbench label` runs on a machine without a GPU (and headless in CI), and Debian's chromium with its driver
# (chromedriver), in which tests/labeler/test_web.py runs the web labeler (`nistbench label --web`) headless.
# Installs only what is missing; uses sudo when not root. Safe to run repeatedly.
#
# When another package manager holds apt's or dpkg's lock (unattended-upgrades on a freshly booted machine), it
# says so and waits for it, at most NISTBENCH_APT_LOCK_TIMEOUT seconds (default 600), then gives up in one line.
# NISTBENCH_APT_PACKAGES (space-separated) and NISTBENCH_APT_LOCKS (colon-separated lock files) replace the
# package list and the locks waited for.
set -euo pipefail
read -r -a PACKAGES <<< "${NISTBENCH_APT_PACKAGES:-libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgbm1 libosmesa6 mesa-vulkan-drivers libvulkan1 chromium chromium-driver}"
IFS=: read -r -a LOCKS <<< "${NISTBENCH_APT_LOCKS:-/var/lib/dpkg/lock-frontend:/var/lib/dpkg/lock:/var/lib/apt/lists/lock}"
TIMEOUT="${NISTBENCH_APT_LOCK_TIMEOUT:-600}"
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

# Wait until no process holds an fcntl lock on any of the lock files (apt and dpkg take fcntl locks).
held() {
  $SUDO python3 - "$@" <<'EOF'
import fcntl, os, sys
for path in sys.argv[1:]:
    try:
        fd = os.open(path, os.O_RDWR)
    except FileNotFoundError:
        continue
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        print(path)
        sys.exit(0)
    finally:
        os.close(fd)
sys.exit(1)
EOF
}
now_ms() { local t=${EPOCHREALTIME/[.,]/}; echo $((t / 1000)); }
start=$(now_ms)
said=""
while lock=$(held "${LOCKS[@]}"); do
  waited_ms=$(( $(now_ms) - start ))
  if [ "$waited_ms" -ge $((TIMEOUT * 1000)) ]; then
    echo "install-system-packages: gave up after ${TIMEOUT} s: another package manager still holds $lock; run this again when it has finished (or set NISTBENCH_APT_LOCK_TIMEOUT)" >&2
    exit 1
  fi
  if [ -z "$said" ]; then
    echo "install-system-packages: another package manager holds $lock (unattended-upgrades?); waiting for it, at most ${TIMEOUT} s" >&2
    said=1
  fi
  sleep 1
done
remaining=$(( TIMEOUT - ($(now_ms) - start) / 1000 ))
[ "$remaining" -gt 10 ] || remaining=10
export DEBIAN_FRONTEND=noninteractive
# apt waits itself too, should another package manager start between the check and apt's own lock
$SUDO apt-get -o DPkg::Lock::Timeout="$remaining" update -qq
$SUDO apt-get -o DPkg::Lock::Timeout="$remaining" install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "install-system-packages: installed ${missing[*]}"
