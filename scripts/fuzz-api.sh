#!/usr/bin/env bash
# Fuzzes the API from its own OpenAPI document (schemathesis, every check and every phase), as the
# operator, as a viewer and with no token, against `fleetloc run --idle` on loopback. Fails on any
# 5xx, any response the document does not list, any schema-valid request refused and any request
# the document forbids that is accepted. Called by scripts/test.sh; needs the fleetloc binary
# built (FLEETLOC_BIN); scripts/setup.sh installs the rest.
set -euo pipefail
cd "$(dirname "$0")/.."

BIN="${FLEETLOC_BIN:?set FLEETLOC_BIN to the fleetloc binary}"
# The tests' setup pins schemathesis and installs it into $VENV (a no-op when it is there).
FLEETLOC_SETUP_TESTS=1 source scripts/setup.sh

work=$(mktemp -d)
server=""
cleanup() {
  if [ -n "$server" ]; then kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; fi
  rm -rf "$work"
}
trap cleanup EXIT

export FLEETLOC_TOKEN="fuzz-operator-$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')"
export FLEETLOC_READ_TOKEN="fuzz-viewer-$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')"
# Port 0: the server picks a free one and prints it.
"$BIN" run --idle --bind 127.0.0.1:0 --db "$work/missions.db" >"$work/server.log" 2>&1 &
server=$!
url=""
for _ in $(seq 1 100); do
  url=$(grep -o 'http://127\.0\.0\.1:[0-9]*' "$work/server.log" | head -1 || true)
  [ -n "$url" ] && break
  kill -0 "$server" 2>/dev/null || { cat "$work/server.log" >&2; echo "fuzz-api: the server did not start" >&2; exit 1; }
  sleep 0.1
done
[ -n "$url" ] || { cat "$work/server.log" >&2; echo "fuzz-api: no address in the server's output" >&2; exit 1; }

status=0
run() {
  local who=$1
  shift
  echo "fuzz-api: $who"
  # schemathesis.toml (next to this script) holds what the checks expect beyond the document.
  if ! "$VENV/bin/schemathesis" --config-file scripts/schemathesis.toml run "$url/api/openapi.json" \
    --checks all --phases examples,coverage,fuzzing,stateful --max-examples 30 --seed 1 \
    --request-timeout 15 --no-color "$@" >"$work/$who.txt" 2>&1; then
    cat "$work/$who.txt"
    status=1
  else
    grep -E "^(Test cases:|  [0-9]+ generated)" "$work/$who.txt" || true
  fi
}
run operator -H "Authorization: Bearer $FLEETLOC_TOKEN"
run viewer -H "Authorization: Bearer $FLEETLOC_READ_TOKEN"
run anonymous
kill -0 "$server" 2>/dev/null || { echo "fuzz-api: the server died" >&2; cat "$work/server.log" >&2; exit 1; }
if grep -q "panicked" "$work/server.log"; then
  echo "fuzz-api: the server panicked" >&2
  grep -A5 panicked "$work/server.log" >&2
  status=1
fi
[ "$status" = 0 ] && echo "fuzz-api: passed"
exit "$status"
