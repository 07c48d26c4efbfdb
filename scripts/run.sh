#!/usr/bin/env bash
# Quick start, part 1: install what is missing, build, and run `fleetloc run` on its embedded
# default (the paper's experiment). Extra arguments go to `fleetloc run`.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
exec cargo run --release --locked --bin fleetloc -- run "$@"
