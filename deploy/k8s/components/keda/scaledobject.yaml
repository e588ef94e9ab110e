# Scale on the work waiting, not on CPU: a replica's CPU is pegged whenever it
# serves anything, so CPU cannot tell one queued patch from a thousand.
# Target: about 30 s of queued work per replica (a 2-core replica serves about
# 12 patches/s; 50K points at the default coverage are 75 patches per step
# pass; see the README's sizing).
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
        query: sum(hybridpf_queue_depth_patches{service="hybridpf"})
        threshold: "360"
        activationThreshold: "1"
