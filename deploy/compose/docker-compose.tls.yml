# TLS at the balancer (the ingress set-up): nginx terminates TLS on the same
# published ports, 8080 (HTTPS) and 50051 (gRPC over TLS), and forwards in
# plain text on the compose network, which nothing outside reaches.
#
#   mkdir -p tls && cp your.crt tls/tls.crt && cp your.key tls/tls.key   # or HYBRIDPF_TLS_DIR
#   docker-compose -f docker-compose.yml -f docker-compose.tls.yml up -d --build
#   curl --cacert ca.pem --data-binary @cloud.ply -H 'content-type: application/octet-stream' \
#        https://localhost:8080/filter > filtered.ply
#
# For TLS at the replicas instead, give the hybridpf service
# HYBRIDPF_TLS_CERT / HYBRIDPF_TLS_KEY and the files (docs/security.md).
version: "2.4"

services:
  balancer:
    command: ["nginx", "-c", "/etc/nginx/nginx-tls.conf", "-g", "daemon off;"]
    volumes:
      - ${HYBRIDPF_TLS_DIR:-./tls}:/etc/nginx/tls:ro
