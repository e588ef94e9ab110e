# HTTP: large clouds and long requests (the service's own limits are 128 MiB
# bodies and 120 s in the base config).
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: hybridpf-http
  annotations:
    nginx.ingress.kubernetes.io/proxy-body-size: 128m
    nginx.ingress.kubernetes.io/proxy-read-timeout: "130"
    nginx.ingress.kubernetes.io/proxy-send-timeout: "130"
    nginx.ingress.kubernetes.io/proxy-request-buffering: "off"
spec:
  ingressClassName: nginx
  tls:
    - hosts: [denoise.example.com]
      secretName: hybridpf-ingress-tls
  rules:
    - host: denoise.example.com
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service:
                name: hybridpf
                port:
                  name: http
---
# gRPC: HTTP/2 to the pods in plain text (the Service's grpc port).
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: hybridpf-grpc
  annotations:
    nginx.ingress.kubernetes.io/backend-protocol: GRPC
    nginx.ingress.kubernetes.io/proxy-body-size: 128m
    nginx.ingress.kubernetes.io/proxy-read-timeout: "130"
spec:
  ingressClassName: nginx
  tls:
    - hosts: [grpc.denoise.example.com]
      secretName: hybridpf-ingress-tls
  rules:
    - host: grpc.denoise.example.com
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service:
                name: hybridpf
                port:
                  name: grpc
