# CPU replicas (the embedded model on burn's flex backend), autoscaled on the
# queue by KEDA. For the prometheus-adapter + HPA alternative, swap the
# component for ../../components/hpa-prometheus-adapter.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
components:
  - ../../components/keda
images:
  - name: hybridpf
    newName: hybridpf
    newTag: cpu
