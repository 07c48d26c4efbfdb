#!/usr/bin/env bash
# Quick start, part 2: install what is missing and run every test (unit, property, integration),
# and check that the benchmarks build.
set -euo pipefail
cd "$(dirname "$0")/.."
FLEETLOC_SETUP_TESTS=1 source scripts/setup.sh
log=$(mktemp)
trap 'rm -f "$log"' EXIT
cargo test --locked --lib --bins --tests 2>&1 | tee "$log"
cargo bench --locked --no-run --quiet
# The API fuzzed from its own OpenAPI document, against the binary the tests just built.
FLEETLOC_BIN="${CARGO_TARGET_DIR:-target}/debug/fleetloc" bash scripts/fuzz-api.sh
# One closing line for the whole run.
awk '/^test result:/ { p += $4; f += $6 } END { printf "tests: %d passed, %d failed\n", p, f }' "$log"
