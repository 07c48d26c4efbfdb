#!/usr/bin/env bash
# Installs what fleetloc needs on Debian 12 and is not there yet. Idempotent: installs only what is
# missing, and touches apt only when something is. Run as root (or with sudo available).
set -euo pipefail

# Debian packages the build and the tests need: OpenCV (the `opencv` crate binds Debian's 4.6
# through libclang at build time).
PACKAGES=(pkg-config libopencv-dev clang libclang-dev)
# The tests also drive a real browser (Debian's Chromium and its WebDriver), fuzz the API with
# schemathesis and read recordings with the reference `mcap` library (both from PyPI, in a virtual
# environment: below), and run a group's members in network namespaces of their own (`ip netns`).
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
# The tests' Python tools from PyPI, pinned, in one virtual environment: the reference `mcap`
# reader the recording tests check recordings with, and schemathesis for the API fuzzer.
if [ "${FLEETLOC_SETUP_TESTS:-0}" = 1 ]; then
  VENV="${FLEETLOC_VENV:-/var/tmp/fleetloc-venv}"
  PY_TOOLS=(schemathesis==4.32.5 mcap==1.6.0)
  installed=$("$VENV/bin/pip" freeze 2>/dev/null | grep -c -x -F -f <(printf '%s\n' "${PY_TOOLS[@]}") || true)
  if [ "$installed" != "${#PY_TOOLS[@]}" ]; then
    echo "setup: installing ${PY_TOOLS[*]} into $VENV" >&2
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "${PY_TOOLS[@]}"
  fi
fi

command -v cargo >/dev/null 2>&1 || {
  echo "setup: no Rust toolchain found (cargo). Install Rust ≥ 1.89 (rustup) and run again." >&2
  exit 1
}
