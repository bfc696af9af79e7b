#!/usr/bin/env bash
# Checks for what the build and the tests need on a Debian machine and
# installs what is missing. Used by `make run`, `make test` and .ci/run, so a
# fresh machine needs nothing typed by hand. Safe to run again: it installs
# nothing that is already there.
set -euo pipefail

# Debian packages the workspace needs today. The list grows with the crates
# that link system libraries (see shared/docs/toolchain.md for the full set:
# libudev-dev for serial and gamepads, libclang-dev for the camera, xvfb and
# mesa for the GUI tests).
PACKAGES=(pkg-config)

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
