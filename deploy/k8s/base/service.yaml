# HTTP (and gRPC for clients that balance per connection) through one virtual IP.
apiVersion: v1
kind: Service
metadata:
  name: hybridpf
spec:
  type: ClusterIP
  selector: {}
  ports:
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
