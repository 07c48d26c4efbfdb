#!/usr/bin/env bash
# The whole test suite N times in a row beside two busy processes, to catch tests that depend on
# the wall clock of a loaded machine. Usage: bash scripts/stress-tests.sh [N] [LOGDIR]
set -uo pipefail
cd "$(dirname "$0")/.."
n=${1:-5}
logs=${2:-$(mktemp -d)}
mkdir -p "$logs"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/fleetloc-target}"
cargo test --locked --lib --bins --tests --no-run >"$logs/build.log" 2>&1 || { echo "build failed: $logs/build.log"; exit 1; }
busy() { while :; do :; done; }
busy & b1=$!
busy & b2=$!
trap 'kill $b1 $b2 2>/dev/null' EXIT
failed=0
for i in $(seq 1 "$n"); do
  start=$(date +%s)
  cargo test --locked --lib --bins --tests >"$logs/run$i.log" 2>&1 || failed=1
  summary=$(awk '/^test result:/ { p += $4; f += $6 } END { printf "%d passed, %d failed", p, f }' "$logs/run$i.log")
  echo "run $i: $summary in $(($(date +%s) - start)) s $(grep -E '^test .* FAILED$' "$logs/run$i.log" | tr '\n' ' ')" | tee -a "$logs/summary.txt"
done
exit $failed
