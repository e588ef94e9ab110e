# hybridpf service image, built from source (multi-stage).
#
#   CPU: docker build -f deploy/docker/Dockerfile -t hybridpf:cpu .
#   GPU: docker build -f deploy/docker/Dockerfile --build-arg BACKEND=wgpu -t hybridpf:gpu .
#
# Without a registry, make the base images first: deploy/docker/make-base-images.sh --builder.
# To package a binary already built on the host instead, see Dockerfile.prebuilt
# (deploy/docker/build-image.sh does either).
ARG BUILDER_IMAGE=rust:1.95-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

FROM ${BUILDER_IMAGE} AS build
ARG BACKEND=cpu
WORKDIR /src
COPY . .
# One profile; the GPU variant adds the wgpu executor (a much longer build).
# The line tables are a third of the binary; the image does not need them.
RUN features=$([ "$BACKEND" = wgpu ] && echo "--features wgpu" || true); \
    cargo build --release --locked --bin hybridpf $features \
    && install -D target/release/hybridpf /out/hybridpf \
    && strip --strip-debug /out/hybridpf

FROM ${RUNTIME_IMAGE}
ARG BACKEND=cpu
ARG GIT_REVISION=unknown
ARG MODEL_VERSION=unknown
COPY --from=build /out/hybridpf /usr/local/bin/hybridpf
COPY deploy/docker/nvidia_icd.json /usr/share/hybridpf/nvidia_icd.json
COPY deploy/docker/runtime-setup.sh /tmp/runtime-setup.sh
RUN sh /tmp/runtime-setup.sh "$BACKEND" && rm /tmp/runtime-setup.sh
LABEL org.opencontainers.image.title="hybridpf" \
      org.opencontainers.image.description="Point-cloud denoising service (HybridPF network)" \
      org.opencontainers.image.revision="${GIT_REVISION}" \
      org.opencontainers.image.licenses="MIT OR Apache-2.0" \
      io.hybridpf.model-version="${MODEL_VERSION}" \
      io.hybridpf.backend="${BACKEND}"
# What the service reads (see `hybridpf serve --help`); inside a container it
# listens on every interface.
# NVIDIA_DRIVER_CAPABILITIES is read by the NVIDIA container toolkit (wgpu
# needs Vulkan, i.e. "graphics"); it changes nothing without a GPU.
ENV HYBRIDPF_HTTP=0.0.0.0:8080 \
    HYBRIDPF_GRPC=0.0.0.0:50051 \
    HYBRIDPF_DRAIN_TIMEOUT_S=30 \
    HYBRIDPF_BACKEND=${BACKEND} \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility,graphics \
    HOME=/tmp
USER 10001:10001
EXPOSE 8080 50051
HEALTHCHECK --interval=10s --timeout=4s --start-period=30s --retries=3 \
    CMD ["/usr/local/bin/hybridpf", "health", "--timeout-s", "3"]
# The binary is PID 1: SIGTERM makes it refuse new work, drain, and exit 0.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/hybridpf"]
CMD ["serve"]
