# The CPU overlay with TLS at the pod (../../components/tls-at-pod).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../cpu
components:
  - ../../components/tls-at-pod
