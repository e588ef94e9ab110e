# The alternative to KEDA: prometheus-adapter publishes the queue depth as a
# per-pod custom metric, with this rule in the adapter's config:
#
#   rules:
#     - seriesQuery: 'hybridpf_predicted_wait_seconds{namespace!="",pod!=""}'
#       resources: {overrides: {namespace: {resource: namespace}, pod: {resource: pod}}}
#       name: {as: hybridpf_predicted_wait_seconds}
#       metricsQuery: 'avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])'
#
# and the HPA keeps each pod's predicted wait near 30 s of queued work.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: hybridpf
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: hybridpf
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Pods
      pods:
        metric:
          name: hybridpf_predicted_wait_seconds
        target:
          type: AverageValue
          averageValue: "30"
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - {type: Pods, value: 1, periodSeconds: 60}
