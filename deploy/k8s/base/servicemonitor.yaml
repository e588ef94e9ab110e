# Prometheus Operator: scrape every pod's /metrics (the queue depth that the
# autoscalers read, latencies, rejections).
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: hybridpf
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: hybridpf
  endpoints:
    - port: http
      path: /metrics
      interval: 10s
