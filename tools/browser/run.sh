#!/usr/bin/env bash
# The viewer in a real browser: starts the built server on ephemeral ports,
# makes a noisy sample shape, runs viewer-test.mjs (playwright-core driving
# Debian's chromium), stops the server. Screenshots go to OUT_DIR.
#
#   bash tools/browser/run.sh [HYBRIDPF_BINARY] [OUT_DIR]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
bin="${1:-$root/target/release/hybridpf}"
out="${2:-$root/target/browser}"
mkdir -p "$out"

# Debian's chromium and node/npm (apt), playwright-core (npm, pinned by package-lock.json).
need=()
command -v chromium >/dev/null || need+=(chromium)
command -v npm >/dev/null || need+=(nodejs npm)
if ((${#need[@]})); then
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -qq "${need[@]}" >/dev/null 2>&1 \
    || { apt-get update -qq && apt-get install -y -qq "${need[@]}" >/dev/null; }
fi
(cd "$here" && npm ci --no-audit --no-fund --silent)

work="$(mktemp -d)"
trap 'kill "${server_pid:-}" 2>/dev/null || true; rm -rf "$work"' EXIT

# A noisy sample shape, as a user would have it: 5,000 points at 1 %.
"$bin" sample --points 5000 "$root/../shared/data/train-meshes/lion-head.off" "$work/clean.ply" >/dev/null
"$bin" noise --level 0.01 "$work/clean.ply" "$work/lion-head-noisy.ply" >/dev/null

# Starts the server with extra flags; sets server_pid and addr once it is ready.
start_server() {
  rm -f "$work/listening"
  RUST_LOG=warn "$bin" serve --http 127.0.0.1:0 --grpc 127.0.0.1:0 "$@" >"$work/listening" 2>>"$out/server.log" &
  server_pid=$!
  for _ in $(seq 600); do
    grep -q 'http=' "$work/listening" 2>/dev/null && break
    sleep 0.1
  done
  addr="$(grep -o 'http=[^ ]*' "$work/listening" | cut -d= -f2)"
  test -n "$addr" || { echo "the server printed no address" >&2; exit 1; }
  for _ in $(seq 1200); do "$bin" health --http "$addr" --timeout-s 1 >/dev/null 2>&1 && break; sleep 0.1; done
}

: >"$out/server.log"
start_server --jobs-dir "$work/jobs"
node "$here/viewer-test.mjs" "http://$addr" "$out" "$work/lion-head-noisy.ply" \
  "$root/tests/fixtures/las/laspy_1.2_fmt3.laz"
kill "$server_pid"; wait "$server_pid" 2>/dev/null || true

# The same page against a server that requires an API key.
key="browser-test-key-0123456789"
start_server --jobs-dir "$work/jobs-key" --api-key "$key"
node "$here/viewer-key-test.mjs" "http://$addr" "$key" "$work/lion-head-noisy.ply"
