# Scale on the work waiting, not on CPU: a replica's CPU is pegged whenever it
# serves anything, so CPU cannot tell one queued patch from a thousand. Each
# replica exports hybridpf_predicted_wait_seconds (its admitted work at its
# own measured rate); the target is 30 s of queued work per replica, a
# quarter of the 120 s beyond which a replica refuses (--max-queue-time-s).
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: hybridpf
spec:
  scaleTargetRef:
    name: hybridpf
  minReplicaCount: 2
  maxReplicaCount: 20
  pollingInterval: 10
  cooldownPeriod: 300
  advanced:
    horizontalPodAutoscalerConfig:
      behavior:
        scaleDown:
          stabilizationWindowSeconds: 300
          policies:
            - {type: Pods, value: 1, periodSeconds: 60}
  triggers:
    - type: prometheus
      metadata:
        serverAddress: http://prometheus-operated.monitoring.svc:9090
        query: sum(hybridpf_predicted_wait_seconds{service="hybridpf"})
        threshold: "30"
        activationThreshold: "1"
