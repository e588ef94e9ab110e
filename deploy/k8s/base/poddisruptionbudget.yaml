apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: hybridpf
spec:
  maxUnavailable: 1
  selector:
    matchLabels: {}
