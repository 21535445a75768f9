#!/usr/bin/env bash
# Installs the system packages Velvet's GPU code and tests need on Debian / Ubuntu when they are
# missing: the Vulkan loader and Mesa's CPU Vulkan driver (lavapipe), and Xvfb with the X11
# libraries for the viewer's headless test. Uses sudo when not run as root.
set -euo pipefail
need=()
have() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
for p in mesa-vulkan-drivers libvulkan1 xvfb xauth libxkbcommon-x11-0 libxcursor1 libxrandr2 libxi6; do
    have "$p" || need+=("$p")
done
if [ ${#need[@]} -eq 0 ]; then
    exit 0
fi
if ! command -v apt-get >/dev/null; then
    echo "warning: not a Debian system; install a Vulkan driver (and Xvfb for the viewer test) yourself" >&2
    exit 0
fi
sudo=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null; then sudo="sudo"; else
        echo "error: need root (or sudo) to install: ${need[*]}" >&2
        exit 1
    fi
fi
echo "== installing ${need[*]}"
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq || true
$sudo apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
