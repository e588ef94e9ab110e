# Only the service ports are reachable; the pods need no egress (the model is
# embedded, nothing is fetched).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: hybridpf
spec:
  podSelector: {}
  policyTypes: [Ingress, Egress]
  ingress:
    - ports:
        - port: 8080
          protocol: TCP
        - port: 50051
          protocol: TCP
  egress: []
