#!/usr/bin/env bash
# Checks for what the build and the tests need on a Debian machine and
# installs what is missing. Used by `make run`, `make test` and .ci/run, so a
# fresh machine needs nothing typed by hand. Safe to run again: it installs
# nothing that is already there.
set -euo pipefail

# Debian packages the workspace needs (shared/docs/toolchain.md):
# - build: pkg-config and libudev-dev (gilrs links libudev);
# - run and test the GUI without a GPU: the Vulkan software rasteriser
#   (lavapipe) and Mesa's EGL/GL, the X11 client libraries eframe loads;
# - look at it: xvfb, xauth, imagemagick (screenshots), xdotool.
PACKAGES=(pkg-config libudev-dev
  mesa-vulkan-drivers libvulkan1 libegl1 libegl-mesa0 libgl1-mesa-dri
  libxkbcommon-x11-0 libx11-xcb1 libxcursor1 libxi6 libxrandr2 libfontconfig1
  xvfb xauth imagemagick xdotool)

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -gt 0 ]; then
  echo "ensure-deps: installing ${missing[*]}"
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "ensure-deps: cargo not found; this project builds with the machine's Rust toolchain (1.95)" >&2
  exit 1
fi
