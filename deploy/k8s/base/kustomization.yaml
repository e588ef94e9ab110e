apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/name: hybridpf
      app.kubernetes.io/part-of: hybridpf
    includeSelectors: true
resources:
  - deployment.yaml
  - service.yaml
  - service-grpc-headless.yaml
  - poddisruptionbudget.yaml
  - networkpolicy.yaml
  - servicemonitor.yaml
configMapGenerator:
  - name: hybridpf-config
    literals:
      # Patches admitted at once over all requests (see the README's sizing).
      - HYBRIDPF_QUEUE_CAPACITY_PATCHES=1024
      # Refuse at once (429 with Retry-After) what would wait longer.
      - HYBRIDPF_MAX_QUEUE_TIME_S=120
      - HYBRIDPF_MAX_POINTS=2000000
      - HYBRIDPF_MAX_BODY_BYTES=134217728
      - HYBRIDPF_REQUEST_TIMEOUT_S=120
      - HYBRIDPF_DRAIN_TIMEOUT_S=30
      - RUST_LOG=info
