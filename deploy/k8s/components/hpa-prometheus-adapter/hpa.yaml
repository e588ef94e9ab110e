# The alternative to KEDA: prometheus-adapter publishes the queue depth as a
# per-pod custom metric, with this rule in the adapter's config:
#
#   rules:
#     - seriesQuery: 'hybridpf_queue_depth_patches{namespace!="",pod!=""}'
#       resources: {overrides: {namespace: {resource: namespace}, pod: {resource: pod}}}
#       name: {as: hybridpf_queue_depth_patches}
#       metricsQuery: 'avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])'
#
# and the HPA keeps the average queue per pod near 360 patches (~30 s of work).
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
          name: hybridpf_queue_depth_patches
        target:
          type: AverageValue
          averageValue: "360"
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - {type: Pods, value: 1, periodSeconds: 60}
