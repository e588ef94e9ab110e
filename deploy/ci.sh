#!/usr/bin/env bash
# Deployment checks, run by .ci/run after the test suite (and by hand):
#  1. the runtime image, built from the binary the test step built, runs
#     read-only as non-root with every capability dropped; it filters a PLY
#     over HTTP (bit-identical to `hybridpf filter`) and gRPC; stopped with a
#     request in flight, that request completes and the container exits 0;
#  2. the compose cluster (3 replicas behind nginx, Prometheus) comes up, every
#     replica is scraped, and a `failover` load test that kills a replica
#     mid-run loses no request;
#  3. every kustomize overlay renders and passes `kubernetes-validate --strict`.
# Installs what is missing (docker.io, debootstrap, docker-compose,
# kubernetes-validate) and starts dockerd if none runs.
set -euo pipefail
cd "$(dirname "$0")/.."
started=$SECONDS
say() { printf '\n== deploy: %s (%d s)\n' "$*" $((SECONDS - started)); }
work=$(mktemp -d)
project=hpfci$$
cleanup() {
  docker-compose -f deploy/compose/docker-compose.yml -p "$project" down -t 5 >/dev/null 2>&1 || true
  docker rm -f "$project-one" >/dev/null 2>&1 || true
  rm -rf "$work"
}
trap cleanup EXIT

say "prerequisites"
missing=()
for tool in docker:docker.io dockerd:docker.io debootstrap:debootstrap docker-compose:docker-compose curl:curl; do
  command -v "${tool%%:*}" >/dev/null || missing+=("${tool##*:}")
done
if [[ ${#missing[@]} -gt 0 ]]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq "${missing[@]}" >/dev/null
fi
command -v kubernetes-validate >/dev/null \
  || python3 -m pip install --quiet --disable-pip-version-check kubernetes-validate
command -v kubectl >/dev/null || { echo "kubectl (for kustomize) is missing" >&2; exit 1; }
if ! docker info >/dev/null 2>&1; then
  nohup dockerd >"$work/dockerd.log" 2>&1 &
  for _ in $(seq 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
  docker info >/dev/null 2>&1 || { tail -20 "$work/dockerd.log" >&2; exit 1; }
fi
# The binaries of the README's build (up to date after the test step).
cargo build --release --workspace --features wgpu --quiet
bin=target/release/hybridpf
loadtest=target/release/hybridpf-loadtest

say "base image and runtime image from the host binary"
deploy/docker/make-base-images.sh
deploy/docker/build-image.sh --prebuilt "$bin" --tag hybridpf:cpu >/dev/null
docker image inspect hybridpf:cpu --format '{{json .Config.Labels}}'

say "one container: read-only, non-root, no capabilities"
mesh=../shared/data/train-meshes/pig.off
"$bin" sample --points 10000 "$mesh" "$work/clean10k.ply" >/dev/null
"$bin" noise --level 0.01 "$work/clean10k.ply" "$work/noisy10k.ply" >/dev/null
"$bin" sample --points 50000 "$mesh" "$work/clean50k.ply" >/dev/null
"$bin" noise --level 0.02 "$work/clean50k.ply" "$work/noisy50k.ply" >/dev/null
docker run -d --name "$project-one" --read-only --cap-drop ALL --security-opt no-new-privileges \
  --tmpfs /tmp -p 127.0.0.1::8080 -p 127.0.0.1::50051 hybridpf:cpu >/dev/null
http_port=$(docker port "$project-one" 8080/tcp | head -1 | sed 's/.*://')
grpc_port=$(docker port "$project-one" 50051/tcp | head -1 | sed 's/.*://')
for _ in $(seq 120); do
  [[ $(docker inspect -f '{{.State.Health.Status}}' "$project-one") == healthy ]] && break
  sleep 1
done
[[ $(docker inspect -f '{{.State.Health.Status}}' "$project-one") == healthy ]] \
  || { docker logs "$project-one" >&2; echo "the container never became healthy" >&2; exit 1; }
[[ $(docker exec "$project-one" id -u) == 10001 ]] || { echo "not running as UID 10001" >&2; exit 1; }
if docker exec "$project-one" sh -c 'echo x > /usr/local/bin/x' 2>/dev/null; then
  echo "the root filesystem is writable" >&2; exit 1
fi
[[ $(docker inspect -f '{{.HostConfig.CapDrop}}' "$project-one") == *ALL* ]]
curl -sf -o "$work/out-http.ply" -H 'content-type: application/octet-stream' \
  --data-binary @"$work/noisy10k.ply" "http://127.0.0.1:$http_port/filter"
"$bin" filter "$work/noisy10k.ply" "$work/out-cli.ply" 2>/dev/null
cmp "$work/out-http.ply" "$work/out-cli.ply"
echo "HTTP answer identical to hybridpf filter"
"$loadtest" steady --http "http://127.0.0.1:$http_port" --grpc "127.0.0.1:$grpc_port" --protocol grpc \
  --input "$work/noisy10k.ply" --concurrency 2 --max-requests 3 --duration-s 120 --report "$work/grpc" \
  | grep -E 'statuses|wrong answers'

say "SIGTERM with a request in flight"
curl -s -o "$work/out-inflight.ply" -w '%{http_code}' -H 'content-type: application/octet-stream' \
  --data-binary @"$work/noisy50k.ply" "http://127.0.0.1:$http_port/filter" >"$work/inflight.code" &
curl_pid=$!
sleep 1.5
docker stop -t 60 "$project-one" >/dev/null
wait $curl_pid
code=$(docker inspect -f '{{.State.ExitCode}}' "$project-one")
echo "in-flight request: HTTP $(cat "$work/inflight.code"); container exit status $code"
[[ $(cat "$work/inflight.code") == 200 && $code == 0 ]]
"$bin" filter "$work/noisy50k.ply" "$work/out-inflight-cli.ply" 2>/dev/null
cmp "$work/out-inflight.ply" "$work/out-inflight-cli.ply"
echo "the drained answer is identical to hybridpf filter"

say "compose cluster: 3 replicas, nginx, Prometheus"
export HYBRIDPF_LB_HTTP=18380 HYBRIDPF_LB_GRPC=15380 HYBRIDPF_PROMETHEUS=19380
docker-compose -f deploy/compose/docker-compose.yml -p "$project" up -d --build --quiet-pull >"$work/compose.log" 2>&1 \
  || { tail -30 "$work/compose.log" >&2; exit 1; }
for _ in $(seq 60); do
  curl -sf "http://127.0.0.1:$HYBRIDPF_LB_HTTP/readyz" >/dev/null && break
  sleep 1
done
up=0
for _ in $(seq 30); do
  up=$(curl -s "http://127.0.0.1:$HYBRIDPF_PROMETHEUS/api/v1/targets" \
    | python3 -c 'import json,sys; print(sum(t["health"]=="up" for t in json.load(sys.stdin)["data"]["activeTargets"]))' 2>/dev/null || echo 0)
  [[ $up == 3 ]] && break
  sleep 2
done
echo "Prometheus scrapes $up replicas"
[[ $up == 3 ]]
victim=$(docker-compose -f deploy/compose/docker-compose.yml -p "$project" ps -q hybridpf | sed -n 2p)
"$loadtest" failover --http "http://127.0.0.1:$HYBRIDPF_LB_HTTP" --input "$work/noisy10k.ply" \
  --concurrency 3 --duration-s 30 --kill-after-s 12 --kill-command "docker kill $victim" \
  --report "$work/failover" | grep -E 'statuses|wrong answers|latency of accepted'
python3 - "$work/failover/report.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
x = r["extra"]
print(f"failover: {r['requests']} requests, {x['lost']} lost ({x['lost_around_kill']} around the kill), "
      f"{r['wrong_answers']} wrong; p99 before the kill {x['latency_before_kill']['p99_s']:.2f} s, "
      f"max around it {x['latency_around_kill']['max_s']:.2f} s")
assert x["kill_succeeded"], "the kill command failed"
assert x["lost"] == 0 and r["wrong_answers"] == 0, "requests were lost or wrong"
PY
echo "balancer log lines about failed upstream attempts (retried): $(docker logs "${project}_balancer_1" 2>&1 | grep -c -E 'upstream|connect\(\) failed' || true)"

say "kustomize overlays, kubernetes-validate --strict"
for overlay in deploy/k8s/overlays/*/; do
  name=$(basename "$overlay")
  kubectl kustomize "$overlay" >"$work/$name.yaml"
  out=$(kubernetes-validate --strict "$work/$name.yaml" 2>&1) || { echo "$out" >&2; exit 1; }
  echo "$out" | sed "s|$work/||"
  ! echo "$out" | grep -q '^ERROR'
done

say "done"
