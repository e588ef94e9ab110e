# gRPC multiplexes every call of a client over one HTTP/2 connection, and a
# ClusterIP Service balances connections, not calls: one client would keep one
# replica busy. This headless Service returns every ready pod's address, so
# gRPC clients balance per call (e.g. `dns:///hybridpf-grpc:50051` with the
# round_robin policy).
apiVersion: v1
kind: Service
metadata:
  name: hybridpf-grpc
spec:
  clusterIP: None
  selector: {}
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
