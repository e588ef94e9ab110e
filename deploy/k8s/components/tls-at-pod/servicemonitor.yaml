# Prometheus scrapes over TLS with a key of its own (a line of the pods' key
# file, also kept in the secret hybridpf-metrics-key under `key`), checking
# the certificate against the CA cert-manager puts in hybridpf-tls.
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: hybridpf
spec:
  endpoints:
    - port: http
      path: /metrics
      interval: 10s
      scheme: https
      tlsConfig:
        serverName: hybridpf
        ca:
          secret:
            name: hybridpf-tls
            key: ca.crt
      authorization:
        type: Bearer
        credentials:
          name: hybridpf-metrics-key
          key: key
