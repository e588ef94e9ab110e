# TLS at the pod: the service terminates TLS itself (nothing travels in clear
# inside the cluster either) and requires an API key. It reads two secrets
# the operator makes (or cert-manager, for the first):
#
#   kubectl create secret tls hybridpf-tls --cert=tls.crt --key=tls.key
#   kubectl create secret generic hybridpf-api-keys --from-file=keys=./keys   # one key per line
#
# Rotating hybridpf-api-keys rotates the keys without a restart (the mounted
# file changes in place and the server re-reads it); a renewed certificate
# takes effect at the next rolling restart. docs/security.md has the rest.
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
patches:
  - path: deployment.yaml
  - path: servicemonitor.yaml
