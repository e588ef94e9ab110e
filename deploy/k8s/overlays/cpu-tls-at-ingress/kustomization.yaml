# The CPU overlay with TLS at the ingress (../../components/tls-at-ingress).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../cpu
components:
  - ../../components/tls-at-ingress
