# A local cluster: N hybridpf replicas (default 3) behind nginx for HTTP and
# gRPC, and a Prometheus that scrapes every replica.
#
#   deploy/docker/build-image.sh --prebuilt target/release/hybridpf   # or without --prebuilt
#   docker-compose -f deploy/compose/docker-compose.yml up -d --build
#   curl --data-binary @cloud.ply -H 'content-type: application/octet-stream' \
#        http://127.0.0.1:8080/filter > filtered.ply
#
# Knobs (environment): HYBRIDPF_IMAGE, HYBRIDPF_REPLICAS, HYBRIDPF_REPLICA_CPUS,
# and the published ports HYBRIDPF_LB_HTTP, HYBRIDPF_LB_GRPC, HYBRIDPF_PROMETHEUS.
# File format 2.4: docker-compose 1.29 (Debian's) honours `scale`, `cpus` and
# health-gated `depends_on` there.
version: "2.4"

services:
  hybridpf:
    image: ${HYBRIDPF_IMAGE:-hybridpf:cpu}
    scale: ${HYBRIDPF_REPLICAS:-3}
    # Each replica's share of the host: a replica runs one executor and wants
    # whole cores (2 cores here: 3 replicas get 0.66 each; see the README).
    cpus: ${HYBRIDPF_REPLICA_CPUS:-0.66}
    mem_limit: 3g
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    tmpfs: [/tmp]
    environment:
      HYBRIDPF_DRAIN_TIMEOUT_S: "30"
      RUST_LOG: info
    # Longer than the drain timeout, so a stop lets accepted work finish.
    stop_grace_period: 40s
    # The image's HEALTHCHECK (`hybridpf health`, i.e. /readyz) gates the balancer.
    expose: ["8080", "50051"]

  balancer:
    build:
      context: .
      dockerfile: nginx.Dockerfile
    image: hybridpf-balancer:local
    depends_on:
      hybridpf:
        condition: service_healthy
    read_only: true
    tmpfs: [/tmp, /run, /var/lib/nginx]
    ports:
      - "127.0.0.1:${HYBRIDPF_LB_HTTP:-8080}:8080"
      - "127.0.0.1:${HYBRIDPF_LB_GRPC:-50051}:50051"

  prometheus:
    build:
      context: .
      dockerfile: prometheus.Dockerfile
    image: hybridpf-prometheus:local
    depends_on: [hybridpf]
    tmpfs: [/prometheus]
    ports:
      - "127.0.0.1:${HYBRIDPF_PROMETHEUS:-9090}:9090"
