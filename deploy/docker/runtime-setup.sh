#!/bin/sh
# Runtime layer of both Dockerfiles: the service user, and for the GPU variant
# the Vulkan loader and NVIDIA's ICD file (the driver itself comes from the
# host through the NVIDIA container toolkit).
set -eu
backend="$1"
# A fixed UID/GID so volumes and security contexts can name it.
if command -v groupadd >/dev/null; then
  groupadd --system --gid 10001 hybridpf
  useradd --system --uid 10001 --gid 10001 --no-create-home --home-dir /nonexistent \
    --shell /usr/sbin/nologin hybridpf
else
  echo "hybridpf:x:10001:" >>/etc/group
  echo "hybridpf:x:10001:10001::/nonexistent:/usr/sbin/nologin" >>/etc/passwd
fi
case "$backend" in
  cpu) rm /usr/share/hybridpf/nvidia_icd.json ;;
  wgpu)
    apt-get update
    apt-get install -y --no-install-recommends libvulkan1
    rm -rf /var/lib/apt/lists/*
    install -D -m 0644 /usr/share/hybridpf/nvidia_icd.json /etc/vulkan/icd.d/nvidia_icd.json
    ;;
  *) echo "BACKEND must be cpu or wgpu, not $backend" >&2; exit 1 ;;
esac
