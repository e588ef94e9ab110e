# TLS at the ingress: ingress-nginx terminates TLS for both protocols and
# forwards plain HTTP and gRPC to the pods over the cluster network (which
# the base network policy confines to the two ports). The certificate is the
# secret hybridpf-ingress-tls (kubectl create secret tls ..., or cert-manager);
# replace the host names with yours. Combine with an API key
# (HYBRIDPF_API_KEY_FILE, as components/tls-at-pod mounts it) where clients
# are not all trusted. docs/security.md has the rest.
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
resources:
  - ingress.yaml
