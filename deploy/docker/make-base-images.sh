#!/usr/bin/env bash
# Makes the base images the Dockerfiles name, for machines that reach a Debian
# mirror but no container registry (air-gapped sites, this project's CI):
#   debian:bookworm-slim   debootstrap --variant=minbase, imported as is.
# With --builder, also rust:1.95-bookworm: the same minbase plus gcc and the
# host's own rustup toolchain (the registry's image cannot be pulled, and
# rustup's servers are not reachable either), for the multi-stage Dockerfile.
# Images that already exist are kept (pass --force to remake them).
set -euo pipefail

mirror="${DEBIAN_MIRROR:-}"
if [[ -z "$mirror" ]]; then
  # The mirror apt already uses (deb822 or one-line sources).
  mirror=$(grep -hoE '^URIs: *\S+|^deb +\S+' /etc/apt/sources.list.d/*.sources /etc/apt/sources.list 2>/dev/null \
    | head -1 | awk '{print $2}' || true)
fi
mirror="${mirror:-http://deb.debian.org/debian}"
force=0 builder=0
for a in "$@"; do
  case "$a" in
    --force) force=1 ;;
    --builder) builder=1 ;;
    *) echo "usage: $0 [--builder] [--force]" >&2; exit 2 ;;
  esac
done

need() { command -v "$1" >/dev/null || { echo "$1 is missing (apt-get install $2)" >&2; exit 1; }; }
need debootstrap debootstrap
need docker docker.io

have() { [[ $force == 0 ]] && docker image inspect "$1" >/dev/null 2>&1; }

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

if ! have debian:bookworm-slim; then
  echo "debootstrap bookworm (minbase) from $mirror"
  debootstrap --variant=minbase bookworm "$work/slim" "$mirror" >"$work/slim.log" 2>&1 \
    || { tail -20 "$work/slim.log" >&2; exit 1; }
  # What the registry's slim image also drops: apt lists, docs, man pages.
  rm -rf "$work/slim"/var/lib/apt/lists/* "$work/slim"/usr/share/doc/* "$work/slim"/usr/share/man/* \
    "$work/slim"/var/cache/apt/*.bin
  tar -C "$work/slim" -c . | docker import \
    --change 'CMD ["bash"]' --change 'ENV LANG=C.UTF-8' - debian:bookworm-slim
fi

if [[ $builder == 1 ]] && ! have rust:1.95-bookworm; then
  need rustc rustup
  toolchain=$(rustc --print sysroot)
  [[ "$(rustc --version)" == rustc\ 1.95.* ]] || { echo "the host's rustc is not 1.95" >&2; exit 1; }
  echo "debootstrap bookworm + gcc, with the host toolchain $toolchain"
  debootstrap --variant=minbase --include=gcc,libc6-dev,ca-certificates,pkg-config,git bookworm \
    "$work/rust" "$mirror" >"$work/rust.log" 2>&1 || { tail -20 "$work/rust.log" >&2; exit 1; }
  mkdir -p "$work/rust/usr/local/rust"
  cp -a "$toolchain"/. "$work/rust/usr/local/rust/"
  # The builder fetches crates: it trusts the certificate authorities the
  # host added (a site's TLS-inspecting proxy, as on this project's CI,
  # whose crates.io answers are signed by such a CA).
  if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
    cp /usr/local/share/ca-certificates/*.crt "$work/rust/usr/local/share/ca-certificates/"
    chroot "$work/rust" update-ca-certificates >/dev/null
  fi
  tar -C "$work/rust" -c . | docker import \
    --change 'ENV PATH=/usr/local/rust/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV CARGO_HOME=/usr/local/cargo' --change 'CMD ["bash"]' - rust:1.95-bookworm
fi
docker image ls --format '{{.Repository}}:{{.Tag}} {{.Size}}' | grep -E '^(debian:bookworm-slim|rust:1.95-bookworm) '
