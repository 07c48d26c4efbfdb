#!/usr/bin/env bash
# Installs what fleetloc needs on Debian 12 and is not there yet. Idempotent: installs only what is
# missing, and touches apt only when something is. Run as root (or with sudo available).
set -euo pipefail

# Debian packages the build and the tests need: OpenCV (the `opencv` crate binds Debian's 4.6
# through libclang at build time).
PACKAGES=(pkg-config libopencv-dev clang libclang-dev)
# The tests also drive a real browser (Debian's Chromium and its WebDriver) and fuzz the API with
# schemathesis from PyPI in a virtual environment (scripts/test.sh sets this), and run a group's
# members in network namespaces of their own (iproute2's `ip netns`).
if [ "${FLEETLOC_SETUP_TESTS:-0}" = 1 ]; then
  PACKAGES+=(chromium chromium-driver python3 python3-venv iproute2)
fi

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "setup: installing ${missing[*]}" >&2
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

if ! command -v cargo >/dev/null 2>&1; then
  for dir in "$HOME/.cargo/bin" /usr/local/cargo/bin; do
    [ -x "$dir/cargo" ] && export PATH="$dir:$PATH"
  done
fi
command -v cargo >/dev/null 2>&1 || {
  echo "setup: no Rust toolchain found (cargo). Install Rust ≥ 1.89 (rustup) and run again." >&2
  exit 1
}
