#!/usr/bin/env bash
# Builds the hybridpf image, labelled with the git revision and the model version.
#   deploy/docker/build-image.sh [--prebuilt BINARY] [--backend cpu|wgpu] [--tag TAG]
# --prebuilt packages a binary already built on the host (Dockerfile.prebuilt:
# no builder image, no network; what CI tests); without it the multi-stage
# Dockerfile builds from source (needs rust:1.95-bookworm and crates.io).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
prebuilt="" backend=cpu tag=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --prebuilt) prebuilt="$2"; shift 2 ;;
    --backend) backend="$2"; shift 2 ;;
    --tag) tag="$2"; shift 2 ;;
    *) echo "usage: $0 [--prebuilt BINARY] [--backend cpu|wgpu] [--tag TAG]" >&2; exit 2 ;;
  esac
done
tag="${tag:-hybridpf:$backend}"
revision=$(git -C "$root" rev-parse --short=12 HEAD 2>/dev/null || echo unknown)
if [[ -n "$(git -C "$root" status --porcelain --untracked-files=no 2>/dev/null)" ]]; then
  revision="$revision-dirty"
fi
# The model version: the digest of the embedded records, the model's and
# its noise head's (what /v1/info describes).
model_version=$(cat "$root/models/default.bpk" "$root/models/noise-head.bpk" | sha256sum | cut -c1-16)
args=(--build-arg "BACKEND=$backend" --build-arg "GIT_REVISION=$revision"
      --build-arg "MODEL_VERSION=$model_version" -t "$tag")
if [[ -n "$prebuilt" ]]; then
  [[ -x "$prebuilt" ]] || { echo "$prebuilt is not an executable" >&2; exit 1; }
  context=$(mktemp -d)
  trap 'rm -rf "$context"' EXIT
  cp "$prebuilt" "$context/hybridpf"
  # Debug info is a third of a release binary; the image does not need it.
  strip --strip-debug "$context/hybridpf" 2>/dev/null || true
  cp "$root"/deploy/docker/{Dockerfile.prebuilt,runtime-setup.sh,nvidia_icd.json} "$context/"
  docker build "${args[@]}" -f "$context/Dockerfile.prebuilt" "$context"
else
  docker build "${args[@]}" -f "$root/deploy/docker/Dockerfile" "$root"
fi
docker image inspect "$tag" --format '{{.RepoTags}} {{.Size}} bytes, labels {{json .Config.Labels}}'
