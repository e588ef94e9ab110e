#!/usr/bin/env bash
# The HTTP API fuzzed from its own contract: schemathesis generates requests
# from the served /openapi.json (valid and invalid query parameters, bodies,
# headers, path parameters) and checks every answer against the document:
# no 5xx, status codes, content types, headers and bodies as documented,
# invalid input refused. Run by .ci/run after the tests; bounded in examples
# and time. Needs the release build (`cargo build --release --workspace
# --features wgpu`) and installs schemathesis if it is missing.
#
#   tools/contract/run.sh [MAX_EXAMPLES (25)] [MAX_SECONDS (300)]
set -euo pipefail
cd "$(dirname "$0")/../.."
examples="${1:-25}"
seconds="${2:-300}"
command -v schemathesis >/dev/null \
  || python3 -m pip install --quiet --disable-pip-version-check 'schemathesis>=4,<5'
bin=target/release/hybridpf
[[ -x $bin ]] || { echo "$bin is missing: build first" >&2; exit 1; }
work=$(mktemp -d)
server=""
cleanup() { [[ -n $server ]] && kill "$server" 2>/dev/null; wait 2>/dev/null; rm -rf "$work"; }
trap cleanup EXIT
# Small patches keep each accepted filter quick; the contract is the same.
"$bin" serve --http 127.0.0.1:0 --grpc 127.0.0.1:0 --patch-size 64 \
  --jobs-dir "$work/jobs" >"$work/out" 2>"$work/log" &
server=$!
for _ in $(seq 100); do grep -q listening "$work/out" 2>/dev/null && break; sleep 0.1; done
http=$(grep -o 'http=[^ ]*' "$work/out" | cut -d= -f2)
[[ -n $http ]] || { cat "$work/log" >&2; echo "the server did not start" >&2; exit 1; }
for _ in $(seq 600); do "$bin" health --http "$http" --timeout-s 1 >/dev/null 2>&1 && break; sleep 0.1; done
# Left out, with reasons:
# - positive_data_acceptance: the bodies are binary point clouds; bytes that
#   fit the schema ("any bytes") are rarely a readable cloud, and the server
#   rightly answers those 400/415, as documented.
# - use_after_free: DELETE /v1/jobs/{id} cancels a job and keeps its record
#   (state "cancelled") until it expires, so a GET after it answers 200 by design.
set +e
schemathesis run "http://$http/openapi.json" \
  --checks all --exclude-checks positive_data_acceptance,use_after_free \
  --max-examples "$examples" --max-time "$seconds" --workers 1 --seed 1 \
  --request-timeout 60 --suppress-health-check all --no-color \
  --report junit --report-dir "$work/report" 2>&1 | tee "$work/st.log"
status=${PIPESTATUS[0]}
set -e
if grep -qiE 'panicked|internal error' "$work/log"; then
  echo "the server logged a panic or an internal error:" >&2
  grep -iE 'panicked|internal error' "$work/log" | head >&2
  status=1
fi
kill -0 "$server" 2>/dev/null || { echo "the server died" >&2; status=1; }
exit "$status"
