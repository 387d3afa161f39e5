#!/usr/bin/env bash
# Tools the tests use to check our output against implementations that are not ours: the
# reference MCAP reader and ROS 2 message decoder (what Foxglove's tooling is built on), and
# Prometheus's `promtool` (Debian's prometheus package) for `blindswitch metrics`, and a real
# browser for the dashboard: Debian's headless Chromium, driven by Playwright (Python; its
# own browser download is not used); and EGL for MuJoCo's offscreen renderer.
set -euo pipefail
if ! python3 -c "import mcap, mcap_ros2" 2>/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check "mcap==1.6.0" "mcap-ros2-support==0.6.0"
fi
if ! python3 -c "import playwright.sync_api" 2>/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check "playwright==1.66.0"
fi
packages=()
command -v promtool >/dev/null || packages+=(prometheus)
command -v chromium-headless-shell >/dev/null || command -v chromium >/dev/null || packages+=(chromium-headless-shell)
# EGL with Mesa's software device: `sim snapshot` renders through MuJoCo offscreen (tests/world.rs).
ldconfig -p | grep -q libEGL_mesa.so || packages+=(libegl1 libegl-mesa0 libgl1-mesa-dri)
if [ ${#packages[@]} -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    echo "install-test-tools: run as root, or install Debian's ${packages[*]} yourself (promtool, a headless Chromium, EGL)" >&2
    exit 1
  fi
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${packages[@]}" >/dev/null
fi
