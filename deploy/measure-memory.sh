#!/usr/bin/env bash
# Peak RSS (VmHWM) of one `hybridpf serve` under the loads of deploy/README.md's
# sizing table: idle, one 50K-point request, four at once, sixteen 10K at once,
# one 500K. Usage: deploy/measure-memory.sh [BINARY] (default target/release/hybridpf).
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/release/hybridpf}
work=$(mktemp -d)
mesh=../shared/data/train-meshes/pig.off
for n in 10000 50000 500000; do
  "$bin" sample --points $n "$mesh" "$work/c$n.ply" >/dev/null
  "$bin" noise --level 0.01 "$work/c$n.ply" "$work/n$n.ply" >/dev/null
done
# One fresh server per row, so each peak is that load's own.
row() {
  local label=$1; shift
  "$bin" serve --http 127.0.0.1:0 --grpc 127.0.0.1:0 >"$work/out" 2>"$work/err" &
  local pid=$!
  for _ in $(seq 120); do grep -q listening "$work/out" 2>/dev/null && break; sleep 0.5; done
  http=$(sed -n 's/.*http=\([^ ]*\).*/\1/p' "$work/out")
  until "$bin" health --http "$http" >/dev/null 2>&1; do sleep 0.5; done
  "$@" >/dev/null
  echo "| $label | $(awk '/VmHWM/ {printf "%.0f MiB", $2/1024}' /proc/$pid/status) |"
  kill -TERM $pid; wait $pid || true
}
post() {
  curl -s -o /dev/null -w '%{http_code} ' -H 'content-type: application/octet-stream' \
    --data-binary @"$1" "http://$http/filter"
}
many() {
  local file=$1 count=$2 pids=()
  for _ in $(seq "$count"); do post "$file" & pids+=($!); done
  wait "${pids[@]}"
}
trap 'rm -rf "$work"' EXIT
echo "| load | peak RSS |"
echo "|---|---|"
row "idle, after the warm-up" true
row "one 50K-point request" post "$work/n50000.ply"
row "four 50K-point requests at once" many "$work/n50000.ply" 4
row "sixteen 10K-point requests at once" many "$work/n10000.ply" 16
row "one 500K-point request" post "$work/n500000.ply"
