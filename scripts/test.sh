#!/usr/bin/env bash
# Quick start, part 2: install what is missing and run every test (unit, property, integration).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
cargo test --locked --all-targets
# Doc tests are not part of --all-targets.
cargo test --locked --doc
